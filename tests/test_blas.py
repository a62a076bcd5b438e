"""A design is the same bits whatever the BLAS threads of the process that computes it (cmdlib.blas)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from cmdlib import blas
from cmdlib.analysis import machine

_DESIGN = """
import sys, numpy as np
from cmdlib.controller import design_controller, paper_settings, polygon_design
import dataclasses
s = dataclasses.replace(paper_settings(), n_c=10, n_r=10)
d, p = design_controller(s), polygon_design(dataclasses.replace(s, n_c=5, n_r=5))
np.savez(sys.argv[1], **{k: np.asarray(getattr(d, k)) for k in ("A", "Psi", "S", "F_w", "F_x", "F_r", "t", "H")},
         **{"poly_" + k: np.asarray(getattr(p, k)) for k in ("F_w", "F_x", "F_r", "t")})
"""


def _design_in_a_process(tmp_path, threads: int):
    env = {k: v for k, v in os.environ.items() if k not in machine.BLAS_THREAD_VARS}
    env.update(OPENBLAS_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads),
               CMDLIB_CACHE_DIR=str(tmp_path / f"cache{threads}"))     # computed afresh, not loaded
    out = tmp_path / f"design{threads}.npz"
    proc = subprocess.run([sys.executable, "-c", _DESIGN, str(out)], env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    return np.load(out)


def test_design_is_bit_identical_under_one_and_two_blas_threads(tmp_path):
    """Without the pin the QP rows differed by up to 5e-16 between 1 and 2 threads."""
    one, two = _design_in_a_process(tmp_path, 1), _design_in_a_process(tmp_path, 2)
    assert sorted(one.files) == sorted(two.files)
    for name in one.files:
        assert one[name].tobytes() == two[name].tobytes(), name


def test_machine_keeps_the_blas_names():
    assert machine.single_blas_thread is blas.single_blas_thread and machine.blas_threads is blas.blas_threads
