"""The book build's helpers (``make book`` runs them), not part of the installed package: run
from the repository root as ``python -m tools.<name>``, imported by each other and by the
tests as ``tools.<name>``. ``ipynb_download`` and ``latex_macros`` are Sphinx extensions
(``_config.yml``)."""
