# Table of contents (Jupyter Book 1.x, sphinx-external-toc format jb-book).
# Entries are paths from the repository root without the suffix.  Every
# notebooks/*.md must be listed here (tests/test_packaging.py checks it).
format: jb-book
root: book/intro
chapters:
  - file: notebooks/02_model
