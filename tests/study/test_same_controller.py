"""The same controller everywhere (issue #32, item 7): a flight of the package, the command line
or an experiment flies the committed tuned configuration of its MPC unless it names another,
checked against the committed JSON read independently (the chosen parameters mapped by the
search space), not against the resolver's own output."""

import json
import subprocess
import sys

import pytest

from eshpc.control.mpc import MpcConfig
from eshpc.study.experiments import hover_push, infeasible_step
from eshpc.study.flights import fly
from eshpc.study.table1 import variant_options
from eshpc.study.tuned import CONFIGS, config_from_params, mpc_config, tuned_config_path


def _committed(controller, wide_seed=None) -> dict:
    """The configuration the committed file says was chosen, as the dict a flight records."""
    doc = json.loads(tuned_config_path(controller, wide_seed).read_text(encoding="utf-8"))
    return config_from_params(controller, doc["chosen"]["params"], doc.get("space", "record")).to_dict()


def _flown(rec) -> dict:
    return rec.metadata["controller_config"]["mpc"]


@pytest.mark.parametrize("controller", ["es-hpc-mpc", "baseline"])
def test_fly_flies_the_committed_tuned_configuration_by_default(controller):
    rec, _ = fly(controller, "hover", duration=0.1)
    assert _flown(rec) == _committed(controller)
    assert rec.metadata["flight"]["config"] == "tuned"
    assert _committed(controller) != MpcConfig().to_dict()  # the test could tell the two apart


def test_config_default_is_the_configuration_of_record_and_a_cfg_wins():
    rec, _ = fly("es-hpc-mpc", "hover", duration=0.1, config="default")
    assert _flown(rec) == MpcConfig().to_dict() and rec.metadata["flight"]["config"] == "default"
    own = MpcConfig(N=10)
    rec, _ = fly("es-hpc-mpc", "hover", duration=0.1, controller_options={"cfg": own})
    assert _flown(rec) == own.to_dict() and rec.metadata["flight"]["config"] == "custom"
    rec, _ = fly("baseline", "hover", duration=0.1, config="wide-s1")
    assert _flown(rec) == _committed("baseline", 1)


def test_an_unknown_configuration_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown configuration 'record'.*tuned, default"):
        fly("es-hpc-mpc", "hover", duration=0.1, config="record")
    assert mpc_config("geometric") is None and set(CONFIGS) >= {"tuned", "default"}


def test_the_experiments_fly_the_tuned_configurations_unless_told():
    exp = hover_push(duration=0.2, sensitivity=False)
    es, nocbf, base = (_flown(exp.flights[k].record) for k in ("es-hpc-mpc", "es-no-cbf", "baseline"))
    assert es == _committed("es-hpc-mpc") and base == _committed("baseline")
    assert nocbf == {**es, "cbf_slack": (1e-6, 1e-6)}  # only the barrier switched off
    rec_default = hover_push(duration=0.2, sensitivity=False, config="default").flights["es-hpc-mpc"].record
    assert _flown(rec_default) == MpcConfig().to_dict()
    step = infeasible_step(state="ideal", include_baseline=False, sensitivity=False)
    assert {k: _flown(f.record)["barrier"]["alpha"] for k, f in step.flights.items()} == \
        {k: _committed("es-hpc-mpc")["barrier"]["alpha"] for k in ("aspect_K", "symmetric_K")}


def test_table1_variants_keep_flying_the_configuration_of_record():
    """A variant is one departure from the record: under fly()'s tuned default it must name it."""
    for controller in ("es-hpc-mpc", "baseline"):
        assert variant_options("default", controller)[1]["cfg"] == MpcConfig()
        assert variant_options("true-state", controller)[1]["cfg"] == MpcConfig()
        assert variant_options("tuned", controller)[1]["cfg"].to_dict() == _committed(controller)


def test_the_command_line_fly_takes_config():
    out = subprocess.run([sys.executable, "-m", "eshpc", "fly", "--trajectory", "hover", "--duration", "0.1",
                          "--json", "--config", "default"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "payload_rmse_m" in json.loads(out.stdout)
    bad = subprocess.run([sys.executable, "-m", "eshpc", "fly", "--config", "record"], capture_output=True, text=True)
    assert bad.returncode == 2 and "invalid choice: 'record'" in bad.stderr


def test_every_committed_seeded_study_is_a_configuration_and_nothing_else_is():
    """CONFIGS names a seeded study's choice exactly when both controllers' files of it are committed,
    read from the data folders independently; every such name flies its own file's choice."""
    from pathlib import Path

    import eshpc
    from eshpc.study.table1 import TUNED_VARIANTS
    from eshpc.study.tuned import STUDY_BUDGETS, STUDY_SEEDS

    data = Path(eshpc.__file__).parent / "data"
    have = {f"{sp}-s{k}" for sp, seeds in STUDY_SEEDS.items() for k in seeds
            if all((data / f"tuning-{sp}" / f"tuned-{c}-s{k}.json").is_file() for c in ("es-hpc-mpc", "baseline"))}
    assert {c for c in CONFIGS if c not in ("tuned", "default")} == have
    assert set(TUNED_VARIANTS) == have | {"tuned"}
    assert "wide-s0" in have  # the wide studies are committed
    for name in have:
        space, seed = name.rsplit("-s", 1)
        for c in ("es-hpc-mpc", "baseline"):
            doc = json.loads((data / f"tuning-{space}" / f"tuned-{c}-s{seed}.json").read_text(encoding="utf-8"))
            assert doc["space"] == space and doc["seed"] == int(seed) and doc["controller"] == c
            assert doc["trials_used"] == STUDY_BUDGETS[space]  # what make tuning-SPACE reruns them to
            assert mpc_config(c, name).to_dict() == config_from_params(c, doc["chosen"]["params"], space).to_dict()
