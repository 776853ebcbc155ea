"""The LGSSM record, its validation, simulation, graph layout."""

from __future__ import annotations

import numpy as np
import pytest

import fgraph as fg
from kalman import LGSSM, build_graph, kalman_filter, kalman_smoother, simulate
from kalman.model import check_inputs, check_observations


def base(**kw):
    args = {
        "A": [[1.0, 0.1], [0.0, 1.0]],
        "C": [[1.0, 0.0]],
        "Q": 0.1 * np.eye(2),
        "R": [[0.5]],
        "m0": [0.0, 0.0],
        "P0": np.eye(2),
    }
    args.update(kw)
    return LGSSM(**args)


# ------------------------------------------------------------------------------- construction
def test_constant_and_per_step_parameters():
    T = 6
    m = base(A=np.stack([np.eye(2)] * (T - 1)), R=np.ones((T, 1, 1)), b=np.zeros((T - 1, 2)), d=[0.5])
    assert (m.n, m.m, m.p, m.horizon) == (2, 1, 0, T)
    assert m.per_step == {"A", "R", "b"}
    assert m.param("A", 3).shape == (2, 2) and m.param("C", 3).shape == (1, 2)
    assert m.stacked("Q", T).shape == (T - 1, 2, 2) and m.stacked("C", T).shape == (T, 1, 2)
    assert m.check_horizon(T) == T
    with pytest.raises(fg.DimensionError, match="T=7 .*given for T=6"):
        m.check_horizon(7)


def test_scalars_are_one_by_one():
    m = LGSSM(A=0.9, C=2.0, Q=1.0, R=0.5, m0=0.0, P0=1.0)
    assert m.A.shape == (1, 1) and m.m0.shape == (1,) and (m.n, m.m) == (1, 1)


def test_per_step_list_names_the_bad_step():
    with pytest.raises(fg.DimensionError, match=r"A\[2\] \(time step 2\): expected shape \(2, 2\)"):
        base(A=[np.eye(2), np.eye(2), np.ones((2, 3))])
    with pytest.raises(fg.ParameterError, match=r"C\[1\] .*NaN.*missing values only in the observations"):
        base(C=[[[1.0, 0.0]], [[np.nan, 0.0]]])


def test_wrong_shapes_name_the_parameter():
    with pytest.raises(fg.DimensionError, match="parameter C: expected shape .*got"):
        base(C=np.ones((1, 3)))
    with pytest.raises(fg.DimensionError, match="parameter Q: expected per-step shape"):
        base(Q=np.ones((4, 3, 3)))
    with pytest.raises(fg.DimensionError, match="parameter A: expected a matrix"):
        base(A=np.ones(2))
    with pytest.raises(fg.DimensionError, match="parameter m0: expected a vector"):
        base(m0=np.zeros((3, 2)))
    with pytest.raises(fg.DimensionError, match="B and D take inputs of different dimensions"):
        base(B=np.ones((2, 1)), D=np.ones((1, 2)))


def test_per_step_lengths_must_agree():
    with pytest.raises(fg.DimensionError, match="disagree on the horizon"):
        base(A=np.stack([np.eye(2)] * 5), C=np.ones((5, 1, 2)))  # A says T=6, C says T=5
    with pytest.raises(fg.DimensionError, match="horizon is 0"):
        base(R=np.ones((0, 1, 1)))


def test_non_psd_noise_names_the_step():
    Q = np.stack([0.1 * np.eye(2)] * 5)
    Q[3] = [[1.0, 0.0], [0.0, -0.5]]
    with pytest.raises(fg.ParameterError, match=r"Q\[3\] \(time step 3\).*indefinite.*-0.5"):
        base(Q=Q)
    with pytest.raises(fg.ParameterError, match="parameter R: .*symmetric"):
        base(C=np.eye(2), R=[[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(fg.ParameterError, match="parameter P0: .*indefinite"):
        base(P0=[[1.0, 2.0], [2.0, 1.0]])
    base(Q=np.zeros((2, 2)), P0=np.zeros((2, 2)))  # semidefinite is fine


def test_nan_and_inf_in_parameters_are_errors():
    with pytest.raises(fg.ParameterError, match="parameter A: contains NaN"):
        base(A=[[np.nan, 0.0], [0.0, 1.0]])
    with pytest.raises(fg.ParameterError, match="parameter b: contains inf"):
        base(b=[np.inf, 0.0])
    with pytest.raises(fg.ParameterError, match="real numeric"):
        base(A=[[1 + 1j, 0], [0, 1]])
    with pytest.raises(fg.ParameterError, match="cannot be read as an array|object array"):
        base(A=[[1.0, 0.0], [1.0]])


def test_replace_validates_again():
    m = base()
    assert m.replace(R=[[2.0]]).R[0, 0] == 2.0
    with pytest.raises(fg.ParameterError, match="parameter R"):
        m.replace(R=[[-1.0]])


# ------------------------------------------------------------------------------- data
def test_nan_in_y_is_missing_inf_is_an_error():
    m = base()
    y = check_observations(m, [[1.0], [np.nan], [2.0]])
    assert np.isnan(y[1, 0])
    with pytest.raises(fg.ParameterError, match="observations y: contains inf"):
        check_observations(m, [[1.0], [np.inf]])
    with pytest.raises(fg.DimensionError, match="expected 1 columns"):
        check_observations(m, np.zeros((3, 2)))
    assert check_observations(m, [1.0, 2.0]).shape == (2, 1)  # 1-D y for m = 1


def test_horizon_zero_is_an_error():
    m = base()
    with pytest.raises(fg.DimensionError, match="at least 1"):
        simulate(m, 0)
    with pytest.raises(fg.DimensionError, match="at least 1"):
        kalman_smoother(m, np.zeros((0, 1)))
    with pytest.raises(fg.DimensionError, match="at least 1"):
        kalman_filter(m, np.zeros((0, 1)))
    with pytest.raises(fg.ParameterError, match="integer"):
        simulate(m, 2.5)


def test_inputs_are_checked():
    m = base(B=np.ones((2, 1)))
    with pytest.raises(fg.ParameterError, match="no inputs u were given"):
        kalman_smoother(m, np.zeros((3, 1)))
    with pytest.raises(fg.ParameterError, match="no input matrices"):
        kalman_smoother(base(), np.zeros((3, 1)), u=np.zeros((3, 1)))
    with pytest.raises(fg.DimensionError, match="inputs u: expected"):
        check_inputs(m, np.zeros((3, 2)), 3)
    assert check_inputs(m, np.ones((2, 1)), 3).shape == (3, 1)  # T-1 rows are enough without D
    with pytest.raises(fg.DimensionError, match="T=3 rows"):
        check_inputs(base(D=np.ones((1, 1))), np.ones((2, 1)), 3)


def test_offsets():
    m = base(B=[[1.0], [2.0]], b=[0.5, 0.0], D=[[3.0]], d=[1.0])
    u = np.array([[1.0], [2.0], [3.0]])
    c, e = m.offsets(3, u)
    np.testing.assert_allclose(c, [[1.5, 2.0], [2.5, 4.0]])
    np.testing.assert_allclose(e, [[4.0], [7.0], [10.0]])


# ------------------------------------------------------------------------------- simulation
def test_simulate_is_seeded_and_has_the_model_moments():
    """Simulated moments of x[2] and y[2] match the model's."""
    A = np.array([[0.9, 0.2], [0.0, 0.8]])
    m = base(A=A, Q=np.diag([0.2, 0.1]), b=[0.1, -0.2], m0=[1.0, -1.0], P0=np.diag([0.5, 0.3]), d=[0.3])
    np.testing.assert_array_equal(simulate(m, 4, seed=5).y, simulate(m, 4, seed=5).y)
    N = 4000
    rng = np.random.default_rng(0)
    sims = [simulate(m, 3, seed=rng) for _ in range(N)]
    x2 = np.array([s.x[2] for s in sims])
    y2 = np.array([s.y[2, 0] for s in sims])
    mean, cov = m.m0, m.P0
    for _ in range(2):
        mean, cov = A @ mean + m.b, A @ cov @ A.T + m.Q
    ymean, yvar = m.C[0] @ mean + 0.3, m.C[0] @ cov @ m.C[0] + m.R[0, 0]
    sd = np.sqrt(np.diag(cov))
    assert np.all(np.abs(x2.mean(0) - mean) < 5 * sd / np.sqrt(N))
    assert abs(y2.mean() - ymean) < 5 * np.sqrt(yvar / N)
    emp = np.cov(x2, rowvar=False)
    se = np.sqrt((np.outer(sd**2, sd**2) + cov**2) / N)
    assert np.all(np.abs(emp - cov) < 5 * se)


def test_simulate_with_inputs_and_singular_noise():
    m = base(B=[[0.0], [1.0]], Q=np.zeros((2, 2)), P0=np.zeros((2, 2)), m0=[0.0, 1.0])
    u = np.ones((4, 1))
    sim = simulate(m, 4, u=u, seed=0)
    # deterministic dynamics: position integrates velocity, velocity grows by u
    np.testing.assert_allclose(sim.x[:, 1], [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(sim.x[:, 0], [0.0, 0.1, 0.3, 0.6])


# ------------------------------------------------------------------------------- graph layout
def test_unrolled_graph_has_the_chain_names_and_masks_missing_rows():
    """build_graph is the chain unrolled: edges ``edge[t]``, nodes ``node[t]``, section ``t`` the transition
    into step ``t`` and its measurement; a missing entry is a zero row and column of the observation
    precision, a fully missing step an all-zero precision."""
    m = base(C=np.eye(2), R=2.0 * np.eye(2))
    y = np.array([[1.0, 2.0], [np.nan, np.nan], [np.nan, 3.0], [np.nan, np.nan]])
    chain = build_graph(m, y)
    g = chain.graph
    assert chain.state == chain.filtered == ("x[0]", "x[1]", "x[2]", "x[3]")
    assert chain.predicted == ("xp[0]", "xp[1]", "xp[2]", "xp[3]")
    assert chain.measurement == ("meas[0]", "meas[1]", "meas[2]", "meas[3]")
    assert chain.observation == ("obs[0]", "obs[1]", "obs[2]", "obs[3]")
    assert chain.transition == ("plus[1]", "plus[2]", "plus[3]") and chain.dynamics == ("A[1]", "A[2]", "A[3]")
    assert set(g.edges) == ({f"{e}[{t}]" for e in ("x", "xp", "y") for t in range(4)}
                            | {f"{e}[{t}]" for e in ("xa", "w") for t in range(1, 4)})
    assert g.edges["x[3]"].is_half and not g.has_cycle
    assert g.conn["A[1]"]["in"] == "x[0]" and g.conn["meas[1]"] == {"out": "x[1]", "in": "xp[1]", "branch": "y[1]"}
    W = [g.nodes[f"obs[{t}]"].message.to("canonical").precision for t in range(4)]
    np.testing.assert_allclose(W[0], 0.5 * np.eye(2))
    np.testing.assert_array_equal(W[1], np.zeros((2, 2)))
    np.testing.assert_allclose(W[2], [[0.0, 0.0], [0.0, 0.5]])
    np.testing.assert_array_equal(W[3], np.zeros((2, 2)))
    assert set(chain.section(0)) == {"prior", "meas[0]", "obs[0]"}
    assert set(chain.section(3)) == {"A[3]", "noise[3]", "plus[3]", "meas[3]", "obs[3]"}
    assert chain.observed.tolist() == [[True, True], [False, False], [False, True], [False, False]]
    drawn = build_graph(m, y[:3], labels={"A": "F", "C": "H"}).graph
    assert drawn.nodes["A[1]"].label == "F" and drawn.nodes["meas[2]"].label == "=|H"
    with pytest.raises(fg.ParameterError, match="labels"):
        build_graph(m, y, labels={"B": "G"})
