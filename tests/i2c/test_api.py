"""The top-level API of i2c: the entry points re-exported by ``import i2c``, and the split modules'
compatibility with the names users import today."""

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

import i2c

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", i2c.__all__)
def test_every_public_name_is_the_object_of_its_home_module(name):
    home = importlib.import_module(i2c._HOME[name])
    assert getattr(i2c, name) is getattr(home, name)


def test_all_lists_exactly_the_lazily_exported_names():
    assert sorted(i2c.__all__) == sorted(i2c._HOME)
    assert set(i2c.__all__) <= set(dir(i2c))


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'solve_everything'"):
        i2c.solve_everything  # noqa: B018


def test_importing_i2c_does_not_import_numpy():
    # python -m i2c sets the BLAS threads in i2c.__main__, which runs after the package is imported
    out = subprocess.run([sys.executable, "-c", "import sys, i2c; print('numpy' in sys.modules)"],
                         cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_names_of_the_split_modules_import_from_where_they_did():
    from i2c.envs import GPSSettings, I2CSettings, ILQRSettings, complex_safe_clip, make  # noqa: F401
    from i2c.envs.base import Env, GPSSettings as G2, Rollout, stack_last  # noqa: F401
    from i2c.lqr import CostObservation, LQRChain, LQRGraph, LQRProblem, LQRSolution  # noqa: F401
    from i2c.lqr import lqr_chain, lqr_graph, solve_lqr  # noqa: F401
    from i2c.lqr import _frozen  # noqa: F401  (i2c.duality imports it)

    assert G2 is GPSSettings
    assert i2c.make is make and i2c.solve_lqr is solve_lqr
