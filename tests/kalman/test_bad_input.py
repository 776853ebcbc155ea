"""Bad options of kalman's public functions raise a named error of the toolkit naming the option (issue
"never silently wrong", item 7), not a raw TypeError or AttributeError from deep inside."""

import numpy as np
import pytest

import fgraph as fg
from kalman import (
    LGSSM,
    NonlinearSSM,
    build_graph,
    chain_schedule,
    em,
    iterated_extended_smoother,
    kalman_filter,
    kalman_smoother,
    linearize,
    sample_posterior,
    simulate,
)

MODEL = LGSSM(A=0.8, C=1.0, Q=1.0, R=0.5, m0=[0.0], P0=1.0)
Y = simulate(MODEL, 8, seed=0).y


@pytest.mark.parametrize(
    "options, match",
    [
        (dict(tol="abc"), r"tol must be a non-negative finite number or None, got 'abc'"),
        (dict(tol=float("nan")), r"tol must be a non-negative finite number, got nan"),
        (dict(tol=-1.0), r"tol must be a non-negative finite number, got -1.0"),
        (dict(tol=True), r"tol must be a non-negative finite number or None, got True"),
        (dict(n_iter=-1), r"n_iter must be an integer >= 0, got -1"),
        (dict(n_iter=2.5), r"n_iter must be an integer >= 0, got 2.5"),
        (dict(n_iter="3"), r"n_iter must be an integer >= 0, got '3'"),
        (dict(em_vars=5), r"em_vars must be 'all' or an iterable of names among \['A'"),
        (dict(em_vars=["A", "Z"]), r"EM cannot learn \['Z'\]"),
    ],
    ids=["tol-string", "tol-nan", "tol-negative", "tol-bool", "n_iter-negative", "n_iter-fraction",
         "n_iter-string", "em_vars-int", "em_vars-unknown"],
)
def test_em_refuses_bad_options_naming_them(options, match):
    with pytest.raises(fg.ParameterError, match=match):
        em(MODEL, Y, **options)


def test_em_takes_zero_iterations_and_a_zero_tolerance():
    assert em(MODEL, Y, n_iter=0).n_iter == 0
    assert em(MODEL, Y, n_iter=2, tol=0).n_iter == 2


def test_em_refuses_a_model_that_is_not_an_lgssm():
    with pytest.raises(fg.ParameterError, match="em takes an LGSSM model first, got dict"):
        em({"A": 1.0}, Y)


def test_smoother_filter_and_schedule_refuse_bad_method_and_chain():
    with pytest.raises(fg.ScheduleError, match=r"unknown smoother method \['rts'\]; the methods are \['dual', 'rts'\]"):
        kalman_smoother(MODEL, Y, method=["rts"])
    with pytest.raises(fg.ParameterError, match="chain= takes a ChainGraph from kalman.build_graph, got str"):
        kalman_smoother(MODEL, Y, chain="graph")
    with pytest.raises(fg.ParameterError, match="chain= takes a ChainGraph from kalman.build_graph, got int"):
        kalman_filter(MODEL, Y, chain=5)
    with pytest.raises(fg.ParameterError, match="chain= takes a ChainGraph"):
        chain_schedule("graph")
    with pytest.raises(fg.ScheduleError, match="unknown smoother method 'foo'"):
        chain_schedule(build_graph(MODEL, Y), method="foo")


@pytest.mark.parametrize("seed", ["x", -1, 1.5, True], ids=["string", "negative", "fraction", "bool"])
def test_simulate_and_sample_refuse_bad_seeds(seed):
    with pytest.raises(fg.ParameterError, match="seed must be None, a non-negative integer or a numpy Generator"):
        simulate(MODEL, 3, seed=seed)
    with pytest.raises(fg.ParameterError, match="seed must be None, a non-negative integer or a numpy Generator"):
        sample_posterior(MODEL, Y, 2, seed=seed)


def test_sample_posterior_refuses_a_bad_count():
    with pytest.raises(fg.ParameterError, match=r"the number of samples n must be a positive integer, got 0"):
        sample_posterior(MODEL, Y, 0)
    with pytest.raises(fg.ParameterError, match=r"the number of samples n must be a positive integer, got True"):
        sample_posterior(MODEL, Y, True)


def test_simulate_refuses_a_model_that_is_not_an_lgssm():
    with pytest.raises(fg.ParameterError, match="simulate takes an LGSSM model first, got str"):
        simulate("model", 3)


@pytest.mark.parametrize("missing", ["A", "C", "Q", "R", "m0", "P0"])
def test_lgssm_refuses_a_required_parameter_given_as_none(missing):
    params = dict(A=1.0, C=1.0, Q=1.0, R=1.0, m0=[0.0], P0=1.0)
    params[missing] = None
    with pytest.raises(fg.ParameterError, match=rf"LGSSM parameters \['{missing}'\] are None"):
        LGSSM(**params)


def test_lgssm_replace_refuses_unknown_parameters():
    with pytest.raises(fg.ParameterError, match=r"LGSSM has no parameter\(s\) \['Z'\]; its parameters are \['A'"):
        MODEL.replace(Z=1.0)


def _nonlinear():
    return NonlinearSSM(f=lambda x, u=None: 0.9 * x, h=lambda x, u=None: x, Q=1.0, R=1.0, m0=[0.0], P0=1.0)


@pytest.mark.parametrize(
    "options, match",
    [
        (dict(max_iter=0), "max_iter must be a positive integer, got 0"),
        (dict(max_iter=True), "max_iter must be a positive integer, got True"),
        (dict(tol="abc"), "tol must be a non-negative finite number, got 'abc'"),
        (dict(tol=None), "tol must be a non-negative finite number, got None"),
        (dict(tol=float("nan")), "tol must be a non-negative finite number, got nan"),
    ],
    ids=["max_iter-zero", "max_iter-bool", "tol-string", "tol-none", "tol-nan"],
)
def test_iterated_extended_smoother_refuses_bad_options(options, match):
    with pytest.raises(fg.ParameterError, match=match):
        iterated_extended_smoother(_nonlinear(), Y, **options)


def test_linearize_checks_its_trajectory_and_inputs():
    model = _nonlinear()
    with pytest.raises(fg.ParameterError, match="nominal trajectory x: expected a real numeric array"):
        linearize(model, "abc")
    with pytest.raises(fg.DimensionError, match=r"nominal trajectory x: expected shape \(T, 1\), got \(3, 2\)"):
        linearize(model, np.zeros((3, 2)))
    with pytest.raises(fg.DimensionError, match=r"inputs u: expected shape \(T, p\) with T=3, got \(5, 1\)"):
        linearize(model, np.zeros((3, 1)), u=np.zeros((5, 1)))
    with pytest.raises(fg.ParameterError, match="expected a NonlinearSSM model first, got LGSSM"):
        linearize(MODEL, np.zeros((3, 1)))
