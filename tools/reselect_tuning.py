r"""Choose the configuration of saved tuning results again by the current selection rule
(:data:`eshpc.study.tuned.SELECTION_RULE`), from their own saved trials, without flying anything.

The committed studies were first chosen by :data:`eshpc.study.tuned.PREVIOUS_SELECTION_RULE`
(issue #32, item 6, says why it changed). Their optuna studies are not committed, so rerunning
``python -m eshpc tune`` would fly every trial again; the saved results hold every trial's
objectives per scenario, which is all the rule reads, and the parameters of every trial on the
Pareto front, which is where the rule's choice lies (:func:`eshpc.study.tuned.reselected` refuses
otherwise). Each file is rewritten atomically; the earlier choice is kept in it under
``reselection``.

Usage::

    python -m tools.reselect_tuning eshpc/data/tuned-*.json eshpc/data/tuning-wide/*.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from eshpc.atomic import strict_json, write_text
from eshpc.study.tuned import load_tuning, reselected


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.reselect_tuning", description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="+", type=Path, help="saved tuning results (.json) to rewrite in place")
    ap.add_argument("--check", action="store_true", help="only report; exit 1 if a file would change")
    args = ap.parse_args(argv)
    changed = 0
    for path in args.results:
        try:
            doc = load_tuning(path)
            new = reselected(doc)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        before, after = doc["chosen"]["trial"], new["chosen"]["trial"]
        text = json.dumps(strict_json(new), indent=1, allow_nan=False) + "\n"
        same = text == path.read_text(encoding="utf-8")  # as saved: tuples and lists are one in JSON
        if not same:
            changed += 1
            if not args.check:
                write_text(path, text)
        print(f"{path}: trial {before} -> {after}" + (" (unchanged)" if same else ""))
    return 1 if args.check and changed else 0


if __name__ == "__main__":
    sys.exit(main())
