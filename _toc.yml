# Parts grow with the project; each lists only chapters that exist.
format: jb-book
root: book/intro
parts:
  - caption: For a course
    chapters:
      - file: book/course
      - file: book/primers
  - caption: The model
    chapters:
      - file: book/hybrid_dynamics
  - caption: Stability and perception
    chapters:
      - file: book/stability
      - file: book/perception
  - caption: Control
    chapters:
      - file: book/mpc
      - file: book/baseline
      - file: book/enforced_clf
  - caption: Estimation
    chapters:
      - file: book/estimation
  - caption: Experiments
    chapters:
      - file: book/simulation_study
      - file: book/robot_experiments
      - file: book/findings
  - caption: Trust
    chapters:
      - file: book/robustness
      - file: book/rounding
  - caption: Using eshpc
    chapters:
      - file: book/using_eshpc
      - file: book/api
      - file: book/benchmarks
  - caption: Appendix
    chapters:
      - file: book/paper_map
      - file: book/notation
      - file: book/notes
      - file: book/references
