# Jupyter Book 1.x configuration.  Build from the repository root (see Makefile):
#   jupyter-book build . --config book/_config.yml --toc book/_toc.yml --path-output book -W --keep-going
# so the notebooks stay in the top-level notebooks/ folder and the HTML lands in
# book/_build/html.  Paths below are relative to the repository root.
title: "cmdlib: dual-mode MPC workbench"
author: the cmdlib authors
copyright: "the cmdlib authors"
logo: ""

# Only files listed in book/_toc.yml are built; the rest of the tree is skipped.
only_build_toc_files: true
exclude_patterns:
  - .venv
  - "**/.venv"
  - .git
  - .ci
  - .pytest_cache
  - "*.egg-info"
  - _build
  - book/_build
  - data
  - tests
  - cmdlib
  - README.md
  - "**.ipynb_checkpoints"

execute:
  execute_notebooks: cache     # re-execute a notebook only when its code cells change
  cache: ""                    # default: book/_build/.jupyter_cache
  timeout: 900                 # seconds per cell
  run_in_temp: false           # cwd = the notebook's folder (notebooks/), as in the tests
  allow_errors: false
  raise_on_error: true         # a failing cell stops the build
  show_tb: true                # ... and prints its traceback
  stderr_output: show

parse:
  myst_enable_extensions:
    - amsmath
    - colon_fence
    - deflist
    - dollarmath
    - substitution

html:
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  use_multitoc_numbering: true
  home_page_in_navbar: true
  extra_footer: ""
  analytics: {}
  comments:
    hypothesis: false
    utterances: false

launch_buttons:
  notebook_interface: jupyterlab
  binderhub_url: ""
  jupyterhub_url: ""
  colab_url: ""
  deepnote_url: ""
  thebe: false

latex:
  latex_documents:
    targetname: cmdlib.tex

sphinx:
  config:
    html_show_sourcelink: false
    myst_heading_anchors: 3
    nb_merge_streams: true
    # Markdown printed by code cells (IPython.display.Markdown tables) renders as GFM tables
    nb_render_markdown_format: gfm
    # no intersphinx inventories: the build never touches the network
    intersphinx_mapping: {}
