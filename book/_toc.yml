# Table of contents (Jupyter Book 1.x, sphinx-external-toc format jb-book).
# Entries are paths from the repository root without the suffix.  Every
# notebooks/*.md must be listed here (tests/test_packaging.py checks it).
format: jb-book
root: book/intro
chapters:
  - file: notebooks/00_scoreboard
  - file: notebooks/01_settings
  - file: notebooks/02_model
  - file: notebooks/03_controller
  - file: notebooks/03h_feasibility
  - file: notebooks/04_simulation
  - file: notebooks/04_timing
  - file: notebooks/05_experiment
  - file: notebooks/06_beyond
  - file: notebooks/07_navigation
  - file: notebooks/08_campaign
  - file: notebooks/09_attribution
  - file: notebooks/10_deploy
