# Two commands do everything on a fresh machine with Python 3.11, make and gcc:
#   make book   - create .venv, install, execute and build the book (_build/html)
#   make test   - create .venv, install, run the whole test suite
PYTHON ?= $(shell command -v python3.11 >/dev/null 2>&1 && echo python3.11 || echo python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: book test fast-book clean help

help:
	@echo "make book   build and execute the whole book into _build/html (ESHPC_FAST=1 for a quick build)"
	@echo "make test   run the whole test suite (builds the FAST book once, in _build/test-book)"
	@echo "make clean  remove builds (keeps .venv)"

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found; install Python 3.11 or run 'make PYTHON=python3 ...'"; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[book,test]"
	touch $(STAMP)

book: $(STAMP)
	ESHPC_BOOK_BUILD=1 $(VENV)/bin/jupyter-book build . --all -W --keep-going
	$(PY) tools/check_book.py _build/html

fast-book:
	ESHPC_FAST=1 $(MAKE) book

test: $(STAMP)
	$(PY) -m pytest

clean:
	rm -rf _build book/_static/anim
