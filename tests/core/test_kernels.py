from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pcavoid.core.clearance import clearance
from pcavoid.core.kernels import KERNELS, Kernel, parse_kernel, register_kernel
from pcavoid.core.smoothing import Edge, kernel_matrix, smooth
from pcavoid.errors import ConfigError

PAPER_AND_PEERS = ["greedy", "gaussian", "rational", "inverse-power", "inverse-shifted", "triangular", "box"]


def test_registry_holds_every_kernel_of_the_table() -> None:
    assert set(PAPER_AND_PEERS) <= set(KERNELS)


def test_gaussian_values_are_the_true_ones_not_the_papers_shifted_table() -> None:
    g = parse_kernel("gaussian").weights(5)
    assert g[0] == 1.0
    assert g[1] == pytest.approx(0.3679, abs=5e-5)
    assert g[2] == pytest.approx(0.0183, abs=5e-5)
    assert g[3] == pytest.approx(0.0001, abs=5e-5)
    assert g[4] == pytest.approx(1.1e-7, rel=0.05)
    assert g[1] == math.exp(-1) and g[4] == math.exp(-16)


def test_default_truncation_radius_is_four_sectors() -> None:
    g = parse_kernel("rational").weights(8)
    assert g[4] == pytest.approx(1 / 17)
    assert g[5:].tolist() == [0.0, 0.0, 0.0]
    assert parse_kernel("rational:radius=inf").weights(8)[7] == pytest.approx(1 / 50)


@pytest.mark.parametrize(
    ("spec", "d", "expected"),
    [
        ("greedy", [0, 1, 2], [1, 0, 0]),
        ("gaussian:w=2", [0, 2], [1, math.exp(-1)]),
        ("rational:a=2,k=1", [0, 2], [1, 0.5]),
        ("inverse-power:k=3", [0, 2], [1, 1 / 9]),
        ("inverse-shifted", [0, 1, 3], [1, 0.25, 1 / 16]),
        ("triangular:l=2", [0, 1, 2, 3], [3, 2, 1, 0]),
        ("triangular:l=1.5", [0, 1, 2], [2.5, 1.5, 0]),
        ("triangular:l=6", [0, 5, 6, 7], [7, 2, 1, 0]),
        ("box:radius=1", [0, 1, 2], [1, 1, 0]),
    ],
)
def test_kernel_formulas(spec: str, d: list[float], expected: list[float]) -> None:
    assert parse_kernel(spec)(np.array(d, dtype=float)) == pytest.approx(expected)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("nope", "unknown kernel 'nope'"),
        ("gaussian:q=1", "has no parameter 'q'"),
        ("gaussian:w=0", "w must be a finite number > 0"),
        ("gaussian:w=abc", "w must be a number"),
        ("gaussian:w", "expected key=value"),
        ("gaussian:w=1,w=2", "w is given twice"),
        ("box:radius=1.5", "radius must be a whole number"),
        ("rational:k=-1", "k must be a finite number > 0"),
    ],
)
def test_bad_kernel_specs_say_what_is_wrong(spec: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_kernel(spec)


def test_triangular_support_is_its_own_radius_unless_given() -> None:
    assert parse_kernel("triangular:l=6").radius == 6
    assert parse_kernel("triangular:l=6,radius=2").weights(4).tolist() == [7, 6, 5, 0]


def test_label_reads_back_to_the_same_kernel() -> None:
    assert parse_kernel(parse_kernel("gaussian:w=1.23456789").label).params == (("w", 1.23456789),)
    for name in PAPER_AND_PEERS:
        k = parse_kernel(name)
        assert parse_kernel(k.label) == k
    assert parse_kernel("gaussian:w=1.5,radius=4").label == "gaussian:w=1.5,radius=4"


def test_users_can_register_a_kernel() -> None:
    register_kernel(
        "test-cauchy2", lambda d, s: 1 / (1 + (d / s) ** 2), {"s": 1.0}, positive={"s"}, replace=True
    )
    k = parse_kernel("test-cauchy2:s=2")
    assert k(np.array([2.0])) == pytest.approx([0.5])
    with pytest.raises(ConfigError, match="already registered"):
        register_kernel("gaussian", lambda d: d)


@given(st.sampled_from(PAPER_AND_PEERS), st.integers(2, 40))
def test_kernel_matrices_are_symmetric(name: str, n: int) -> None:
    m = kernel_matrix(Kernel(name), n)
    assert np.array_equal(m, m.T)
    wrap = kernel_matrix(Kernel(name), n, Edge.WRAP, full_circle=True)
    assert np.array_equal(wrap, wrap.T)


profiles = st.lists(st.floats(0.0, 30.0), min_size=2, max_size=72)


@given(profiles)
def test_greedy_leaves_p_unchanged(r: list[float]) -> None:
    ranges = np.array(r)
    centers = np.linspace(-1.5, 1.5, ranges.size)
    p = clearance(ranges, centers, 1.0, 1.0)
    q = smooth(p, Kernel("greedy"))
    assert np.allclose(q, p, rtol=1e-12, atol=1e-15)


@given(profiles, st.sampled_from(PAPER_AND_PEERS), st.sampled_from(list(Edge)))
def test_q_sums_to_one_or_is_all_zero(r: list[float], name: str, edge: Edge) -> None:
    ranges = np.array(r)
    p = clearance(ranges, np.zeros(ranges.size), 1.0, 0.0)
    q = smooth(p, Kernel(name), edge, full_circle=True)
    total = q.sum()
    assert total == pytest.approx(1.0) or (total == 0 and not p.any())
    assert (q >= 0).all()


def test_edge_modes() -> None:
    k = Kernel("box", radius=1)
    trunc = kernel_matrix(k, 4)
    assert trunc[:, 0].tolist() == [1, 1, 0, 0]
    renorm = kernel_matrix(k, 4, Edge.RENORMALIZE)
    assert renorm[:, 0].tolist() == [0.5, 0.5, 0, 0]
    assert renorm[:, 1].tolist() == pytest.approx([1 / 3, 1 / 3, 1 / 3, 0])
    wrap = kernel_matrix(k, 4, Edge.WRAP, full_circle=True)
    assert wrap[:, 0].tolist() == [1, 1, 0, 1]
    with pytest.raises(ConfigError, match="360"):
        kernel_matrix(k, 4, Edge.WRAP, full_circle=False)
