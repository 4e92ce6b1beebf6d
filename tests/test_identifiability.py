"""Identifiability analysis checked against hand-computed cases: observability indices O1–O5 from
their definitions (Sun & Hollerbach 1997), correlations of a 2-parameter Gram matrix inverted by
hand, the rank threshold from both sides, null combinations and identifiable sums of columns built
to be dependent, and a partial ``free`` mask."""
import numpy as np
import pytest

from drake_calib.estimation.identifiability import (
    _rref, analyze, combination_vector, format_combination, numerical_rank, observability_indices)


def _with_singular_values(s, m, seed=0):
    """An (m, len(s)) matrix with singular values s (random orthonormal U and V)."""
    rng = np.random.default_rng(seed)
    U = np.linalg.qr(rng.normal(size=(m, len(s))))[0]
    V = np.linalg.qr(rng.normal(size=(len(s), len(s))))[0]
    return U @ np.diag(s) @ V.T


# ---------------------------------------------------------------- O1 … O5 from their definitions
def test_observability_indices_match_their_definitions_on_singular_values_4_2_1():
    # m = 5 rows: O1 = (σ1 σ2 σ3)^(1/3) / √m = 2/√5; O2 = σmin/σmax = 1/4; O3 = σmin = 1;
    # O4 = σmin²/σmax = 1/4; O5 = 1 / Σ 1/σi = 1 / (1/4 + 1/2 + 1) = 4/7
    o = observability_indices(np.array([4.0, 2.0, 1.0]), 5)
    assert o == pytest.approx({"O1": 2 / np.sqrt(5), "O2": 0.25, "O3": 1.0, "O4": 0.25,
                               "O5": 4 / 7}, rel=1e-12)
    assert list(o) == ["O1", "O2", "O3", "O4", "O5"]


def test_observability_indices_separate_the_largest_and_smallest_value():
    # σ = (9, 3): O2 = 1/3, O3 = 3, O4 = 9/9 = 1, O5 = 1/(1/9 + 1/3) = 9/4, O1 = √27/√2
    o = observability_indices(np.array([9.0, 3.0]), 2)
    assert o == pytest.approx({"O1": np.sqrt(27) / np.sqrt(2), "O2": 1 / 3, "O3": 3.0,
                               "O4": 1.0, "O5": 9 / 4}, rel=1e-12)


def test_analyze_reports_observability_of_the_weighted_jacobian_in_display_units():
    J = _with_singular_values([4.0, 2.0, 1.0], 5)
    ident = analyze(J, ["a", "b", "c"])
    assert ident.rows == 5 and ident.rank == 3
    assert ident.observability == pytest.approx(
        {"O1": 2 / np.sqrt(5), "O2": 0.25, "O3": 1.0, "O4": 0.25, "O5": 4 / 7}, rel=1e-9)


def test_no_identifiable_direction_has_no_indices_and_no_correlations():
    ident = analyze(np.zeros((6, 2)), ["a", "b"])
    assert ident.rank == 0 and ident.observability == {} and ident.correlations.shape == (0, 0)
    assert ident.condition_number == float("inf") and not ident.identifiable.any()


# ---------------------------------------------------------------- rank threshold, condition number
def test_numerical_rank_counts_values_strictly_above_the_tolerance():
    assert numerical_rank(np.array([1.0, 1e-5])) == 1           # exactly at 1e-5 · σmax: zero
    assert numerical_rank(np.array([1.0, 1.01e-5])) == 2
    assert numerical_rank(np.array([2.0, 1.9e-5])) == 1          # relative to σmax, not absolute
    assert numerical_rank(np.array([1.0, 0.5, 0.1]), rank_tol=0.2) == 2
    assert numerical_rank(np.array([])) == 0 and numerical_rank(np.array([0.0, 0.0])) == 0


@pytest.mark.parametrize("delta, rank", [(2.2e-5, 2), (1.8e-5, 1)])
def test_rank_threshold_from_both_sides_on_nearly_parallel_columns(delta, rank):
    # unit columns at angle δ: singular values √(1 ± cos δ), ratio ≈ δ/2 against RANK_TOL 1e-5;
    # the column scales (1000 and 0.001) must not matter (columns are normalised first)
    J = np.array([[1000.0, 1e-3 * np.cos(delta)], [0.0, 1e-3 * np.sin(delta)], [0.0, 0.0]])
    assert analyze(J, ["a", "b"]).rank == rank


def test_condition_number_is_that_of_the_column_normalised_jacobian():
    # unit columns with cosine c = 0.6: Gram [[1, c], [c, 1]], σ = √(1 ± c), cond = √(1.6/0.4) = 2
    J = np.array([[1000.0, 0.006], [0.0, 0.008], [0.0, 0.0], [0.0, 0.0]])
    ident = analyze(J, ["a", "b"])
    assert ident.condition_number == pytest.approx(2.0, rel=1e-12)
    assert ident.singular_values == pytest.approx([np.sqrt(1.6), np.sqrt(0.4)], rel=1e-12)


# ---------------------------------------------------------------- correlations
def _pair_jacobian(eps):
    # columns: a = e1, b = e1 + eps·e2 (nearly a), c = e3. Gram of (a, b) = [[1, 1], [1, 1+ε²]],
    # its inverse (1/ε²)[[1+ε², −1], [−1, 1]]: ρ(a, b) = −1/√(1+ε²); c uncorrelated
    return np.array([[1.0, 1.0, 0.0], [0.0, eps, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])


def test_correlation_of_neighbouring_parameters_by_hand():
    ident = analyze(_pair_jacobian(0.1), ["a", "b", "c"])
    rho = -1 / np.sqrt(1.01)
    assert ident.correlations == pytest.approx(
        np.array([[1.0, rho, 0.0], [rho, 1.0, 0.0], [0.0, 0.0, 1.0]]), abs=1e-12)
    pairs = ident.strong_correlations()
    assert [(a, b) for a, b, _ in pairs] == [("a", "b")]
    assert pairs[0][2] == pytest.approx(rho, rel=1e-12)


def test_strong_correlation_threshold_from_both_sides():
    ident = analyze(_pair_jacobian(0.1), ["a", "b", "c"])
    rho = 1 / np.sqrt(1.01)     # 0.99504
    assert len(ident.strong_correlations(rho - 1e-9)) == 1
    assert ident.strong_correlations(rho + 1e-9) == []


def test_strong_correlations_scan_every_pair_strongest_first():
    # a, b, c with b ≈ a (ε = 0.1) and d ≈ c more loosely (ε = 0.3); a and c, b and d independent:
    # pairs (a, b) |ρ| = 1/√1.01, (c, d) |ρ| = 1/√1.09; every non-neighbour pair is zero
    J = np.zeros((6, 4))
    J[0, :2] = 1.0
    J[1, 1] = 0.1
    J[2, 2:] = 1.0
    J[3, 3] = 0.3
    ident = analyze(J, ["a", "b", "c", "d"])
    pairs = ident.strong_correlations(0.5)
    assert [(a, b) for a, b, _ in pairs] == [("a", "b"), ("c", "d")]
    assert [abs(r) for _, _, r in pairs] == pytest.approx([1 / np.sqrt(1.01), 1 / np.sqrt(1.09)])
    assert ident.to_dict()["strong_correlations"] == [
        {"a": a, "b": b, "rho": r} for a, b, r in ident.strong_correlations()]


# ---------------------------------------------------------------- dependent columns
def test_identical_columns_give_their_difference_as_null_and_their_sum_as_identifiable():
    rng = np.random.default_rng(1)
    u, v = rng.normal(size=12), rng.normal(size=12)
    J = np.column_stack([v, u, u])                     # d1 and base_z act identically
    ident = analyze(J, ["a1", "d1", "base_z"])
    assert ident.rank == 2 and ident.num_free == 3
    assert ident.null_combinations == [{"d1": 1.0, "base_z": -1.0}]
    assert ident.group_sums == [{"d1": 1.0, "base_z": 1.0}]
    # the base frame absorbs the dependent DH term (priority base > marker > the rest)
    assert list(ident.identifiable) == [True, False, True]
    assert "d1 − base_z" in ident.summary() and "d1 + base_z" in ident.summary()


def test_a_chain_of_three_dependent_columns_has_one_identifiable_sum():
    rng = np.random.default_rng(2)
    u, v = rng.normal(size=10), rng.normal(size=10)
    J = np.column_stack([v, 2 * u, u, u])           # d2 (in units twice as large), d3, d4
    ident = analyze(J, ["a", "d2", "d3", "d4"])
    assert ident.rank == 2
    # null space {x : 2 x_d2 + x_d3 + x_d4 = 0}: rref rows (d2 + 2·d4)…, pivots in order
    null = np.array([combination_vector(c, ident.names) for c in ident.null_combinations])
    assert np.allclose(J @ null.T, 0.0, atol=1e-9) and np.linalg.matrix_rank(null) == 2
    assert ident.null_combinations == [{"d2": 0.5, "d4": -1.0}, {"d3": 1.0, "d4": -1.0}]
    sums = ident.group_sums
    assert len(sums) == 1
    s = combination_vector(sums[0], ident.names)
    assert s / np.max(np.abs(s)) == pytest.approx([0.0, 1.0, 0.5, 0.5])   # ∝ (2, 1, 1)


def test_partial_free_mask_analyses_only_the_free_columns():
    rng = np.random.default_rng(3)
    u, v = rng.normal(size=9), rng.normal(size=9)
    J = np.column_stack([v, u, u, v + u])
    names = ["a", "d1", "base_z", "c"]
    # all free: rank 2 of 4 (c = a + d1, base_z = d1)
    assert analyze(J, names).rank == 2
    # a fixed, d1 and base_z free (dependent), c fixed: rank 1 of 2, base_z kept
    ident = analyze(J, names, free=[False, True, True, False])
    assert ident.num_free == 2 and ident.rank == 1
    assert list(ident.identifiable) == [False, False, True, False]
    assert ident.null_combinations == [{"d1": 1.0, "base_z": -1.0}]
    assert ident.subset_gram == pytest.approx(np.array([[u @ u]]))
    # a, d1, c free without base_z: rank 2 of 3, c = a + d1 the null direction
    ident = analyze(J, names, free=[True, True, False, True])
    assert ident.num_free == 3 and ident.rank == 2 and not ident.identifiable[2]
    assert ident.null_combinations == [{"a": 1.0, "c": -1.0}, {"d1": 1.0, "c": -1.0}] or \
        ident.null_combinations == [{"a": 1.0, "d1": 1.0, "c": -1.0}]
    null = np.array([combination_vector(c, names) for c in ident.null_combinations])
    assert np.allclose(J @ null.T, 0.0, atol=1e-9)
    assert ident.to_dict()["free"] == 3


def test_priority_decides_which_of_two_identical_columns_is_kept():
    rng = np.random.default_rng(4)
    u, v = rng.normal(size=8), rng.normal(size=8)
    J = np.column_stack([u, v, u])
    assert list(analyze(J, ["p", "q", "r"], priority=[0, 0, 1]).identifiable) == [False, True, True]
    assert list(analyze(J, ["p", "q", "r"], priority=[1, 0, 0]).identifiable) == [True, True, False]
    assert list(analyze(J, ["p", "marker_x", "r"]).identifiable)[1] is np.True_


# ---------------------------------------------------------------- helpers
def test_rref_by_hand():
    A = np.array([[0.0, 2.0, 4.0], [1.0, 1.0, 1.0]])
    assert _rref(A) == pytest.approx(np.array([[1.0, 0.0, -1.0], [0.0, 1.0, 2.0]]))
    # a zero column is skipped, a dependent row dropped
    assert _rref(np.array([[0.0, 1.0], [0.0, 2.0]])) == pytest.approx(np.array([[0.0, 1.0]]))
    assert _rref(np.array([[1.0, 2.0], [2.0, 4.0], [3.0, 6.0]])) == pytest.approx(
        np.array([[1.0, 2.0]]))


def test_format_combination_writes_signs_and_non_unit_coefficients():
    assert format_combination({"base_z": 1.0, "d1": -1.0}) == "base_z − d1"
    assert format_combination({"a": -2.0, "b": 0.5, "c": 1.0}) == "−2·a + 0.5·b + c"
    assert format_combination({"a": -1.0}) == "−a"
    assert format_combination({}) == ""
    assert combination_vector({"b": 2.0, "a": -1.0}, ["a", "b", "c"]) == pytest.approx(
        [-1.0, 2.0, 0.0])


def test_confounding_names_a_non_geometric_term_in_a_null_direction_and_a_correlated_one():
    rng = np.random.default_rng(5)
    u, v, w, x = rng.normal(size=(4, 20))
    # comp2 acts like d2 (a null direction); harm1 nearly like a1 (correlated, still identifiable)
    J = np.column_stack([u, v, v, u + 0.05 * x, w])
    names = ["a1", "d2", "comp2", "harm1", "b"]
    groups = {"a1": "dh", "d2": "dh", "comp2": "compliance", "harm1": "harmonic", "b": "dh"}
    warnings = analyze(J, names).confounding(groups)
    assert len(warnings) == 2
    assert warnings[0].startswith("comp2 not identifiable") and "d2 − comp2" in warnings[0]
    assert "gravity torques" in warnings[0]
    assert warnings[1].startswith("harm1 is confounded with a1") and "turn" in warnings[1]
    assert analyze(J, names, free=[True, True, False, True, True]).confounding(groups, 0.9999) == []


def test_summary_text_of_a_hand_made_case():
    rng = np.random.default_rng(1)
    u, v = rng.normal(size=12), rng.normal(size=12)
    ident = analyze(np.column_stack([v, u, u]), ["a1", "d1", "base_z"])
    s = ident.summary()
    lines = s.splitlines()
    assert lines[0] == (f"rank 2 of 3 free parameters; condition number of the identifiable "
                        f"directions {ident.condition_number:.4g}")
    assert lines[1:4] == ["dependent combinations (act identically, only their complement is "
                          "identifiable):", "  d1 − base_z",
                          "identifiable sums of dependent groups: d1 + base_z"]
    o = ident.observability
    assert lines[4] == "observability: " + ", ".join(f"{k} {o[k]:.4g}" for k in
                                                    ("O1", "O2", "O3", "O4", "O5"))
    assert lines[5] == "strongly correlated pairs (|ρ| ≥ 0.9) of the identifiable subset: 0"
    full = analyze(np.column_stack([v, u]), ["a1", "d1"]).summary().splitlines()
    assert full[1:4] == ["dependent combinations (act identically, only their complement is "
                         "identifiable):", "  none", "identifiable sums of dependent groups: none"]
    d = ident.to_dict()
    assert d["rank"] == 2 and d["free"] == 3 and d["identifiable_subset"] == ["a1", "base_z"]
    assert d["dependent_combinations"] == ["d1 − base_z"] and d["identifiable_sums"] == ["d1 + base_z"]
    assert d["singular_values"] == pytest.approx(list(ident.singular_values))
    assert d["condition_number"] == ident.condition_number and d["observability"] == o


@pytest.mark.parametrize("pairs, ellipsis", [(10, False), (11, True)])
def test_summary_lists_ten_strong_pairs_then_an_ellipsis(pairs, ellipsis):
    # `pairs` independent pairs (x_k, y_k ≈ x_k): exactly that many strongly correlated pairs
    rng = np.random.default_rng(2)
    base = np.linalg.qr(rng.normal(size=(4 * pairs, 2 * pairs)))[0]
    J = np.column_stack([c for k in range(pairs)
                         for c in (base[:, 2 * k], base[:, 2 * k] + 0.1 * base[:, 2 * k + 1])])
    names = [n for k in range(pairs) for n in (f"x{k}", f"y{k}")]
    ident = analyze(J, names)
    assert len(ident.strong_correlations()) == pairs
    s = ident.summary()
    assert f"of the identifiable subset: {pairs}" in s
    assert s.count(" ~ ") == 10 and s.endswith("\n  …") == ellipsis


@pytest.mark.parametrize("group, remedy", [
    ("compliance", "poses that spread the gravity torques further would separate them"),
    ("harmonic", "poses that spread the joint over more of its turn would separate them"),
    ("scale", "only an independently known length (a calibrated artefact) fixes it"),
    ("hayati", "more varied poses may separate them")])
def test_confounding_message_of_each_term_group(group, remedy):
    rng = np.random.default_rng(6)
    u, v = rng.normal(size=(2, 10))
    ident = analyze(np.column_stack([v, u, u]), ["a1", "d2", "t"])
    assert ident.confounding({"a1": "dh", "d2": "dh", "t": group}) == [
        f"t not identifiable on these poses: d2 − t changes no prediction (only its complement "
        f"is estimated; {remedy})"]


@pytest.mark.parametrize("group", ["base", "dh", "joint", "marker", "target"])
def test_geometric_terms_are_never_reported_as_confounded(group):
    rng = np.random.default_rng(6)
    u, v, w = rng.normal(size=(3, 10))
    ident = analyze(np.column_stack([v, u, u, v + 0.01 * w]), ["a1", "d2", "t", "s"])
    assert ident.confounding({"a1": "dh", "d2": "dh", "t": group, "s": group}) == []
    assert ident.confounding({"a1": "dh", "d2": "dh", "t": group, "s": "harmonic"}) == [
        f"s is confounded with a1 on these poses (correlation "
        f"{ident.correlations[0, -1]:+.3f}): their estimates trade against each other; poses that "
        "spread the joint over more of its turn would separate them"]


def test_two_separate_dependent_groups_and_a_third_coefficient():
    rng = np.random.default_rng(8)
    u, v, w = rng.normal(size=(3, 15))
    # a = b (one group), c = 3·d (another): nulls a − b and c − 3·d written with d's 1/3
    J = np.column_stack([u, u, 3 * v, v, w])
    ident = analyze(J, ["a", "b", "c", "d", "e"])
    assert ident.null_combinations == [{"a": 1.0, "b": -1.0}, {"c": 1.0, "d": -3.0}] or \
        ident.null_combinations == [{"a": 1.0, "b": -1.0}, {"c": 0.333333, "d": -1.0}]
    assert ident.group_sums[0] == {"a": 1.0, "b": 1.0}
    assert ident.group_sums[1] == {"c": 1.0, "d": 0.333333}
    assert np.max(np.abs(ident.null_basis), axis=0) == pytest.approx([1.0, 1.0])
    assert ident.free.dtype == bool and ident.identifiable.dtype == bool
    assert "identifiable sums of dependent groups: a + b, c + 0.3333·d" in ident.summary()


def test_rref_swaps_in_the_largest_pivot_below():
    A = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 2.0, 0.0]])
    assert _rref(A) == pytest.approx(np.eye(3))
    assert numerical_rank(np.array([2.0])) == 1


def test_custom_rank_tolerance_is_used():
    # unit columns 0.1 rad apart: σ = √(1 ± cos 0.1), ratio 0.0501
    J = np.array([[1.0, np.cos(0.1)], [0.0, np.sin(0.1)], [0.0, 0.0]])
    assert analyze(J, ["a", "b"]).rank == 2
    assert analyze(J, ["a", "b"], rank_tol=0.06).rank == 1
    assert analyze(J, ["a", "b"], rank_tol=0.04).rank == 2


@pytest.mark.parametrize("names, kept", [
    (["marker_z", "base_z"], [False, True]),       # base before marker
    (["d1", "marker_x"], [False, True]),           # marker before the rest
    (["base_x", "d1"], [True, False])])
def test_default_priority_base_then_marker_then_the_rest(names, kept):
    u, v = np.random.default_rng(9).normal(size=(2, 8))
    assert list(analyze(np.column_stack([u, u, v]), names + ["x"]).identifiable[:2]) == kept


def test_strong_pairs_sorted_by_strength_not_by_name():
    J = np.zeros((6, 4))
    J[0, :2] = 1.0
    J[1, 1] = 0.3            # (a, b): |ρ| = 1/√1.09, the weaker
    J[2, 2:] = 1.0
    J[3, 3] = 0.1            # (c, d): |ρ| = 1/√1.01
    ident = analyze(J, ["a", "b", "c", "d"])
    assert [(a, b) for a, b, _ in ident.strong_correlations(0.5)] == [("c", "d"), ("a", "b")]
    lines = ident.summary().splitlines()
    assert lines[-3] == "strongly correlated pairs (|ρ| ≥ 0.9) of the identifiable subset: 2"
    assert lines[-2].startswith("  c ~ d: -0.995") and lines[-1].startswith("  a ~ b: -0.958")
    # |ρ| exactly at the threshold counts
    rho = abs(ident.correlations[0, 1])
    assert len(ident.strong_correlations(rho)) == 2


def test_confounding_with_the_term_first_and_groups_not_listed():
    rng = np.random.default_rng(10)
    u, v, x = rng.normal(size=(3, 20))
    # the harmonic term listed before the DH parameter it trades with; "q" not in groups: DH
    J = np.column_stack([u + 0.05 * x, u, v])
    ident = analyze(J, ["h1", "a1", "q"])
    w = ident.confounding({"h1": "harmonic", "a1": "dh"})
    assert len(w) == 1 and w[0].startswith("h1 is confounded with a1 on these poses")
    w = ident.confounding({"h1": "hayati", "a1": "dh"})
    assert w[0].endswith("their estimates trade against each other; more varied poses may "
                         "separate them")


def test_format_combination_of_a_positive_non_unit_first_term():
    assert format_combination({"a": 0.5, "b": -1.0}) == "0.5·a − b"
    assert format_combination({"a": 1.0000001, "b": 2.0}) == "a + 2·b"


# ---------------------------------------------------------------- the numpy/LAPACK helpers
@pytest.mark.parametrize("shape, rank", [((12, 5), 5), ((12, 6), 4), ((4, 7), 4), ((6, 6), 2)])
def test_qr_pivots_equal_scipy_column_pivoted_qr(shape, rank):
    import scipy.linalg
    from drake_calib.estimation.identifiability import qr_pivots
    rng = np.random.default_rng(sum(shape) + rank)
    A = rng.normal(size=(shape[0], rank)) @ rng.normal(size=(rank, shape[1]))
    A *= np.logspace(0, 2, shape[1])                   # distinct column norms
    piv = qr_pivots(A)
    assert piv.tolist() == scipy.linalg.qr(A, mode="economic", pivoting=True)[2].tolist()
    assert sorted(piv.tolist()) == list(range(shape[1]))
    # the pivoted R has a non-increasing diagonal in magnitude (what pivoting means)
    d = np.abs(np.diag(np.linalg.qr(A[:, piv], mode="r")))
    assert np.all(d[:-1] >= d[1:] - 1e-9 * d[0])
    assert qr_pivots(np.zeros((0, 3))).tolist() == [0, 1, 2]


def test_qr_pivots_fall_back_to_scipy_without_the_shipped_lapack(monkeypatch):
    import scipy.linalg
    from drake_calib.estimation import identifiability as ident
    A = np.random.default_rng(1).normal(size=(9, 4)) * [1.0, 100.0, 10.0, 1000.0]
    want = scipy.linalg.qr(A, mode="economic", pivoting=True)[2].tolist()
    monkeypatch.setattr(ident, "_LAPACK", [None])
    assert ident.qr_pivots(A).tolist() == want


def test_scipy_lapack_is_loaded_once():
    from drake_calib.estimation.identifiability import _scipy_lapack
    f = _scipy_lapack()
    assert f is _scipy_lapack()
    assert f is None or callable(f)


@pytest.mark.parametrize("shape, rank", [((3, 5), 3), ((6, 4), 2), ((4, 4), 4), ((2, 6), 1)])
def test_null_space_equals_scipy_s(shape, rank):
    import scipy.linalg
    from drake_calib.estimation.identifiability import null_space
    rng = np.random.default_rng(shape[0] * 10 + shape[1])
    A = rng.normal(size=(shape[0], rank)) @ rng.normal(size=(rank, shape[1]))
    N, S = null_space(A), scipy.linalg.null_space(A)
    assert N.shape == S.shape == (shape[1], shape[1] - rank)
    np.testing.assert_allclose(N @ N.T, S @ S.T, atol=1e-12)       # the same subspace
    np.testing.assert_allclose(N.T @ N, np.eye(shape[1] - rank), atol=1e-12)
    np.testing.assert_allclose(A @ N, 0.0, atol=1e-12)
