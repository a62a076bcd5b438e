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
  # The book reads offline: nothing on any page is fetched from outside the book
  # (book/check.py opens every page with all other hosts blocked and fails on any request).
  #
  # The extension list is Jupyter Book 1.x's default list, given in full so that
  # sphinx_thebe is left out: its inline script is added twice by Sphinx 7 (a page error,
  # "Identifier 'THEBE_JS_URL' has already been declared") and points at a CDN; the book has
  # no live kernels (launch_buttons.thebe is false).  jupyter-book appends
  # sphinx_jupyterbook_latex and sphinx_multitoc_numbering itself.
  #
  # MathJax 3 is served from the build: sphinx-mathjax-offline (PyPI) ships MathJax 3.2.2 with
  # its fonts, copies it into _static/mathjax and points mathjax_path there.  It is a Sphinx
  # extension; django-static-mathjax ships the same MathJax 3.2.2 but as a Django static-files
  # app, which would need its folder wired into html_static_path by hand.
  local_extensions:
    # book/_ext/offline_book.py (path relative to book/): executed .ipynb downloads,
    # plain-text page titles, each inline script once
    offline_book: _ext
  config:
    extensions:
      - sphinx_togglebutton
      - sphinx_copybutton
      - myst_nb
      - jupyter_book
      - sphinx_comments
      - sphinx_external_toc
      - sphinx.ext.intersphinx
      - sphinx_design
      - sphinx_book_theme
      - sphinx-mathjax-offline
      - offline_book
    mathjax_path: mathjax/tex-chtml.js
    html_show_sourcelink: false
    # The book's own figures are "Figure n" so they cannot be mistaken for the paper's "Fig. n"; a
    # reproduction of one of the paper's figures ("Fig. 4 of the paper, reproduced: ...") has no book
    # number at all (book/_ext/offline_book.py), so its caption does not contradict itself.
    numfig_format:
      figure: "Figure %s"
      table: "Table %s"
    myst_heading_anchors: 3
    nb_merge_streams: true
    # Markdown printed by code cells (IPython.display.Markdown, e.g. report.markdown_table)
    # is parsed like the page itself: pipe tables, and $...$ math rendered by MathJax
    # (the "gfm" format left the math as raw text).  A "|" inside a cell must be written "\|".
    nb_render_markdown_format: myst
    # No widget manager: nothing embeds require.js or @jupyter-widgets/html-manager from a CDN.  The
    # book's explorers (cmdlib.plots.explorer) are Bokeh standalone output with BokehJS inline in
    # the page, so they need neither a kernel nor the network.
    nb_ipywidgets_js: {}
    # Code cells tagged hide-input / hide-output / hide-cell fold into a <details> element
    # (plain HTML, works offline) behind this prompt; remove-input / remove-output /
    # remove-cell drop them from the page.  README.md, "Writing a notebook", shows the syntax.
    nb_code_prompt_show: "Show code cell {type}"
    nb_code_prompt_hide: "Hide code cell {type}"
    # no intersphinx inventories: the build never touches the network
    intersphinx_mapping: {}
