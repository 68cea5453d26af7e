"""Central-difference checks of a batched objective's gradient, shared by the gradient tests."""

import numpy as np


def assert_matches_central_differences(fobj, theta, grad, indices, min_checked: int) -> None:
    """``grad`` (B, P) of ``fobj`` ((B, P) → (B,)) at ``theta`` agrees with central differences at
    h = 1e-6 for the parameters ``indices``, wherever the rollout is smooth in ±h (the differences
    at 1e-5 and 1e-6 agree: no contact event inside the step); at least ``min_checked`` entries."""
    checked = 0
    for j in indices:
        fd = {}
        for h in (1e-5, 1e-6):
            e = np.zeros(theta.shape[-1])
            e[j] = h
            fd[h] = (np.asarray(fobj(theta + e)) - np.asarray(fobj(theta - e))) / (2 * h)
        smooth = np.abs(fd[1e-5] - fd[1e-6]) <= 1e-3 * (1 + np.abs(fd[1e-6]))
        np.testing.assert_allclose(grad[smooth, j], fd[1e-6][smooth], rtol=1e-3, atol=1e-4)
        checked += int(smooth.sum())
    assert checked >= min_checked, f"only {checked} smooth entries checked"
