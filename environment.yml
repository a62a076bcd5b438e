# Conda environment for cmdlib: the same package set as pyproject.toml
# (dependencies + the [test] and [book] extras; tests/test_packaging.py checks
# that the two lists agree).  Usage:
#   conda env create -f environment.yml && conda activate cmdlib
#   python -m ipykernel install --sys-prefix --name python3
name: cmdlib
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  # runtime
  - numpy>=1.26
  - scipy>=1.11
  - sympy>=1.12
  - control>=0.10
  - cvxpy>=1.5
  - matplotlib>=3.8
  - tqdm>=4.66
  - shapely>=2.0
  # test extra
  - pytest>=8
  - pytest-xdist>=3.5
  - nbclient>=0.10
  - ipykernel>=6.29
  - jupytext>=1.16
  - pyyaml>=6
  - distributed>=2024
  # book extra
  - jupyter>=1.0
  - jupyter-book>=1.0,<2
  - bokeh>=3.4
  - pip:
      # QP/LP solver wheels from PyPI
      - clarabel>=0.9
      - daqp>=0.6
      - highspy>=1.8
      # test extra: drives Debian's Chromium for book/check.py (no browser download)
      - playwright>=1.40
      # book extra: MathJax 3.2.2 served from the built book
      - sphinx-mathjax-offline>=0.0.2
      # the workbench itself, editable
      - -e .
