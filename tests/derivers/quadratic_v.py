"""V models shared by the deriver tests (imported as a plain module: pytest puts this directory on
sys.path for the tests in it)."""
import numpy as np

from esrl.models.base import VModel


class QuadV(VModel):
    """V(x) = -(x - g)^T W (x - g) (wrapped dims taken the short way round), exact gradient."""

    capabilities = frozenset({"value", "grad", "symbolic"})

    def __init__(self, W, g, wrap=None):
        self.W = np.atleast_2d(np.asarray(W, float))
        self.g = np.asarray(g, float)
        self.wrap = wrap

    def _d(self, x):
        d = np.atleast_2d(np.asarray(x, float)) - self.g
        if self.wrap is not None:
            d[:, self.wrap] = (d[:, self.wrap] + np.pi) % (2 * np.pi) - np.pi
        return d

    def value(self, x):
        d = self._d(x)
        return -np.einsum("bi,ij,bj->b", d, self.W, d)

    def grad(self, x):
        return -self._d(x) @ (self.W + self.W.T)


class ValueOnlyV(VModel):
    """A V without a gradient (what QSPD and RSPD refuse)."""

    def value(self, x):
        return np.zeros(len(np.atleast_2d(x)))
