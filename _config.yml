# Jupyter Book 1.x configuration (pinned jupyter-book>=1.0.4,<2; 2.x ignores this file)
title: "ES-HPC-MPC from first principles"
author: "The eshpc authors"
copyright: "2026"
logo: ""
only_build_toc_files: true
exclude_patterns: [".pytest_cache/*", ".hypothesis/*", ".ci/*", ".venv/*", "_build/*", "tests/*", "figures/*", "README.md", "**/.ipynb_checkpoints", "tools/*"]

execute:
  # A page is executed again only when its code cells change; tools/book_cache.py (run by
  # `make book` first) empties this cache whenever anything else the outputs depend on changed:
  # the eshpc package, dependencies, FAST/full mode, any page's code, the files pages read.
  execute_notebooks: cache
  timeout: 3600            # per cell: Table I flies 800 flights (about 30 min in a slow hour, pages sharing the cores)
  raise_on_error: true     # a failing cell fails the build
  allow_errors: false
  stderr_output: remove-warn

parse:
  myst_enable_extensions:
    - dollarmath
    - amsmath
    - colon_fence
    - deflist
    - substitution

bibtex_bibfiles:
  - references.bib

html:
  use_repository_button: false
  use_issues_button: false
  home_page_in_navbar: true

latex:                     # `make pdf` (optional): the book as one PDF, animations as still frames
  latex_engine: xelatex      # Unicode text (ħ, ≥, →) without per-character declarations
  use_jupyterbook_latex: false   # its class needs bbm.sty (texlive-fonts-extra, 1 GB); Sphinx's own class does not
  latex_documents:
    targetname: eshpc.tex

sphinx:
  local_extensions:            # the tools package, found from the book's root
    tools.ipynb_download: ./   # each notebook page downloadable as .ipynb, generated at build time
    tools.latex_macros: ./     # the PDF gets the MathJax macros below as LaTeX \newcommands
    tools.paper_refs: ./       # {paper}`21` -> "paper (21)": the paper's equation numbers, never the book's
  extra_extensions:
    - sphinx-mathjax-offline   # MathJax served from _static: the book renders math with no network
    - sphinx.ext.autodoc       # the API reference (book/api.md) is generated from the docstrings
    - sphinx.ext.napoleon      # a few docstrings use NumPy-style sections
  config:
    html_static_path: ["book/_static"]   # animations are written to book/_static/anim by the pages
    html_css_files: ["eshpc.css"]
    nb_render_markdown_format: myst
    math_eqref_format: "eq. ({number})"    # the book's equations read "eq. (3)", the paper's "paper (21)" ({paper} role)
    autodoc_member_order: bysource
    autodoc_typehints: description          # hints shown as parameter types, not in long signatures
    autodoc_typehints_format: short
    autodoc_preserve_defaults: true         # defaults shown as written (SystemParams(), not a repr)
    add_module_names: false
    nb_execution_show_tb: true
    bibtex_reference_style: author_year
    suppress_warnings: ["mystnb.unknown_mime_type"]
    mathjax3_config:
      tex:
        macros:
          R: "\\mathbb{R}"
          vxi: "\\boldsymbol{\\xi}"
          dvxi: "\\dot{\\boldsymbol{\\xi}}"
          ddvxi: "\\ddot{\\boldsymbol{\\xi}}"
          xL: "\\mathbf{x}_L"
          vL: "\\dot{\\mathbf{x}}_L"
          aL: "\\ddot{\\mathbf{x}}_L"
          xQ: "\\mathbf{x}_Q"
          vQ: "\\dot{\\mathbf{x}}_Q"
          aQ: "\\ddot{\\mathbf{x}}_Q"
          xLC: "\\mathbf{x}^{\\mathcal{C}}_L"
          ez: "\\mathbf{e}_3"
          Rq: "\\mathbf{R}(\\mathbf{q})"
          J: "\\mathbf{J}"
          om: "\\boldsymbol{\\omega}"
          tauv: "\\boldsymbol{\\tau}"
