"""Parameter standard errors from the Fisher information (regression.fisher_std)."""

import numpy as np

from semidae.core.diagnose.regression import fisher_std


def test_matches_the_inverse_across_scales():
    # columns spanning ten decades: the plain inverse is exact here in double precision after
    # scaling, so fisher_std must agree with it to round-off
    rng = np.random.default_rng(0)
    J = rng.normal(size=(200, 3)) * np.array([1e6, 1.0, 1e-4])
    ref = np.sqrt(np.diag(np.linalg.inv((J / np.linalg.norm(J, axis=0)).T @ (J / np.linalg.norm(J, axis=0))))) \
        / np.linalg.norm(J, axis=0)
    assert np.allclose(fisher_std(J), ref, rtol=1e-10)
    assert np.allclose(fisher_std(J, scale=4.0), 2 * ref, rtol=1e-10)


def test_unidentified_parameters_are_nan_not_tiny():
    # a column that is twice another: neither of the two is identified, the others are; a
    # pseudo-inverse of the unscaled JᵀJ gives the small-scale column a std 1e10 too small
    rng = np.random.default_rng(1)
    J = rng.normal(size=(200, 3)) * np.array([1e6, 1.0, 1e-4])
    J2 = np.c_[J, 2 * J[:, 1]]
    sd = fisher_std(J2)
    assert np.isnan(sd[1]) and np.isnan(sd[3])
    # the identified ones keep the std of the model with the combination p1 + 2 p3 as one parameter
    ref = fisher_std(J)
    assert np.allclose(sd[[0, 2]], ref[[0, 2]], rtol=1e-6)
    assert np.all(np.isnan(fisher_std(np.zeros((5, 2)))))
