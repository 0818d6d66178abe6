"""x' = A x by (ridge) least squares: the smallest method that meets the contract."""

import numpy as np

from lfdbench import Interval, Method, validate_demos


class ToyLinear(Method):
    """Linear field x' = A x fitted by ridge least squares on all samples."""

    name = "toy_linear"
    display_name = "Toy linear"
    version = "0.3.0"
    param_constraints = {"ridge": Interval(float, 0, None)}
    reference = "none (test plugin)"

    def __init__(self, ridge=0.0):
        self.ridge = ridge

    def fit(self, demos):
        demos = validate_demos(demos)
        X = np.vstack([d.x for d in demos])
        V = np.vstack([d.xdot for d in demos])
        gram = X.T @ X + float(self.ridge) * np.eye(X.shape[1])
        self.A_ = np.linalg.solve(gram, X.T @ V).T
        self.fit_info_ = {"n_samples": int(len(X))}
        return self

    def predict(self, X):
        self._check_fitted()
        return np.asarray(X, float) @ self.A_.T

    def choices(self):
        return {"regulariser": "ridge on A, weight `ridge`"}
