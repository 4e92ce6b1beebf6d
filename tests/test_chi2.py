"""The χ² quantiles drake-calib computes without scipy.stats, against scipy.stats (the oracle)."""
import numpy as np
import pytest
import scipy.stats

from drake_calib.estimation.chi2 import chi2_median, chi2_ppf


@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999, 1 - 1e-3, 1 - 1e-6])
def test_chi2_ppf_matches_scipy(p):
    k = np.arange(1, 301)
    np.testing.assert_allclose(chi2_ppf(p, k), scipy.stats.chi2.ppf(p, k), rtol=1e-13, atol=0)
    assert chi2_ppf(p, 1000) == pytest.approx(scipy.stats.chi2.ppf(p, 1000), rel=1e-13)
    assert isinstance(chi2_ppf(p, 6), float)


def test_chi2_median_and_fallbacks():
    assert chi2_median(6) == pytest.approx(scipy.stats.chi2.median(6), rel=1e-14)
    rows = np.array([[6, 3], [1, 6]])
    np.testing.assert_allclose(chi2_ppf(0.999, rows), scipy.stats.chi2.ppf(0.999, rows),
                               rtol=1e-13)
    # non-integer dof and low probabilities go to scipy itself
    assert chi2_ppf(0.999, 2.5) == scipy.stats.chi2.ppf(0.999, 2.5)
    assert chi2_ppf(0.01, 4) == scipy.stats.chi2.ppf(0.01, 4)


def test_pivoted_qr_and_null_space_match_scipy():
    """identifiability's pivoted QR (LAPACK dgeqp3 called directly) and null space (numpy)
    against scipy.linalg, including exactly tied and dependent columns."""
    import scipy.linalg

    from drake_calib.estimation.identifiability import null_space, qr_pivots
    rng = np.random.default_rng(0)
    for t in range(300):
        m, n = int(rng.integers(1, 60)), int(rng.integers(1, 50))
        A = rng.normal(size=(m, n)) * rng.uniform(0.01, 100, n)
        if t % 3 == 0:
            k = int(rng.integers(1, n + 1))
            A = A[:, :k] @ rng.normal(size=(k, n))
        if t % 5 == 0:
            A[:, rng.integers(n)] = A[:, 0]
        np.testing.assert_array_equal(qr_pivots(A),
                                      scipy.linalg.qr(A, mode="economic", pivoting=True)[2])
        N, Ns = null_space(A), scipy.linalg.null_space(A)
        assert N.shape == Ns.shape
        if N.shape[1]:   # the same subspace (bases may differ by a rotation)
            np.testing.assert_allclose(N @ N.T, Ns @ Ns.T, atol=1e-10)
