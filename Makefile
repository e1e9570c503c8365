# Two commands do everything on a fresh machine with Python 3.11, make and gcc:
#   make book   - create .venv, install, execute and build the book (_build/html)
#   make test   - create .venv, install, run the whole test suite
#   make pdf    - optional: the book as a PDF (needs a TeX installation, see TEX_PACKAGES)
PYTHON ?= $(shell command -v python3.11 >/dev/null 2>&1 && echo python3.11 || echo python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# The lock file: every package version of the book's and the tests' environment (pyproject.toml keeps ranges)
LOCK   := constraints.txt

.PHONY: book test fast-book pdf clean help lock tuning-wide tuning-horizon

# The PDF needs XeLaTeX, latexmk, xindy and the FreeFont family (Debian/Ubuntu package names):
TEX_PACKAGES := latexmk texlive-xetex texlive-latex-recommended texlive-latex-extra texlive-fonts-recommended tex-gyre fonts-freefont-otf xindy

help:
	@echo "make book   build and execute the whole book into _build/html (ESHPC_FAST=1 for a quick build)"
	@echo "make test   run the whole test suite (builds the FAST book once, in _build/test-book)"
	@echo "make pdf    optional: the book as one PDF, _build/latex/eshpc.pdf (needs XeLaTeX; ESHPC_FAST=1 for a quick one)"
	@echo "make tuning-wide  rerun the wide-space tuning studies, both MPCs, every sampler seed (hours; resumes; BUDGET=N continues)"
	@echo "make tuning-horizon  the same for the horizon space (N and dt tuned too)"
	@echo "make clean  remove builds (keeps .venv)"
	@echo "make lock   re-resolve pyproject.toml's ranges and rewrite the lock file, constraints.txt"

$(STAMP): pyproject.toml $(LOCK)
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found; install Python 3.11 or run 'make PYTHON=python3 ...'"; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -c $(LOCK) --upgrade pip
	$(PY) -m pip install --quiet -c $(LOCK) -e ".[book,test]"
	$(PY) -m eshpc check-lock $(LOCK)
	touch $(STAMP)

# Regenerate the lock from a fresh resolution of pyproject.toml's ranges (a deliberate upgrade;
# rebuild the book afterwards and commit both). Written to a temporary file, then renamed.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install --quiet --upgrade pip
	.venv-lock/bin/python -m pip install --quiet -e ".[book,test]"
	{ sed -n '/^#/p;/^#/!q' $(LOCK); .venv-lock/bin/python -m pip freeze --all --exclude-editable | grep -v '^setuptools=='; } > $(LOCK).tmp
	mv $(LOCK).tmp $(LOCK)
	rm -rf .venv-lock

# Every kernel, worker and CLI run of a build or a test session imports the package: its bytecode
# is written once here (where PYTHONDONTWRITEBYTECODE is set, each process would compile it again)
BYTECODE := $(PY) -m compileall -q eshpc

book: $(STAMP)
	@$(BYTECODE)
	ESHPC_BOOK_BUILD=1 $(PY) -m tools.book_cache _build
	ESHPC_BOOK_BUILD=1 $(PY) -m tools.pre_execute _build
	ESHPC_BOOK_BUILD=1 $(VENV)/bin/jupyter-book build . --all -W --keep-going
	$(PY) -m tools.check_book _build/html

fast-book:
	ESHPC_FAST=1 $(MAKE) book

pdf: $(STAMP)
	@for tool in xelatex latexmk xindy; do command -v $$tool >/dev/null || { \
	  echo "error: $$tool not found; the PDF needs a TeX installation: sudo apt-get install $(TEX_PACKAGES)"; exit 2; }; done
	@fc-list | grep -q FreeSerif || { echo "error: the FreeSerif font is missing: sudo apt-get install fonts-freefont-otf"; exit 2; }
	ESHPC_BOOK_BUILD=1 $(VENV)/bin/jupyter-book build . --all --builder pdflatex
	@test -s _build/latex/eshpc.pdf && echo "PDF: _build/latex/eshpc.pdf"

# The second run: the experiment claims again with the condensing kernel compiled for this CPU
# (-march=native, FMA), the numeric path another machine takes: a claim must not depend on it.
test: $(STAMP)
	@$(BYTECODE)
	$(PY) -m pytest -n auto --dist loadgroup --durations=25
	ESHPC_NUMERICS=native $(PY) -m pytest -n auto -m claim -p no:cacheprovider -q

# The seeded tuning studies of the chapter *Simulation study* (the wide space, and the horizon space,
# which also tunes N and dt): both MPCs, every sampler seed of eshpc.study.tuned.STUDY_SEEDS, to the
# budget of the committed ones (STUDY_BUDGETS) unless BUDGET=... says otherwise. Hours on 2 cores;
# each study resumes from its file in results/tuning-SPACE/, and a larger BUDGET continues it. The
# chosen configurations replace the committed ones in eshpc/data/tuning-SPACE/ (atomically).
BUDGET ?=
tuning-wide tuning-horizon: tuning-%: $(STAMP)
	@$(BYTECODE)
	@mkdir -p results/tuning-$* eshpc/data/tuning-$*
	@budget=$${BUDGET:-$$($(PY) -c 'from eshpc.study.tuned import STUDY_BUDGETS; print(STUDY_BUDGETS["$*"])')}; \
	for seed in $$($(PY) -c 'from eshpc.study.tuned import STUDY_SEEDS; print(*STUDY_SEEDS["$*"])'); do \
	  for c in es-hpc-mpc baseline; do \
	    $(PY) -m eshpc tune --controller $$c --space $* --budget $$budget --seed $$seed \
	      --study results/tuning-$*/$$c-s$$seed.db --out eshpc/data/tuning-$*/tuned-$$c-s$$seed.json || exit 1; \
	  done; \
	done

clean:
	rm -rf _build book/_static/anim
