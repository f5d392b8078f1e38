"""Tables and references of the least_squares instances (numpy and scipy only, no evopt import).

Run: python problems/_derivations/least_squares_references.py; it rewrites each instance's
table.csv and prints the reference numbers that are in its reference.toml.
"""
from pathlib import Path

import numpy as np
from scipy import optimize

HERE = Path(__file__).resolve().parents[1]
rng = np.random.default_rng(2024)


def write(name, A, y, sd):
    cols = {f"a{j}": A[:, j] for j in range(A.shape[1])}
    import csv
    with open(HERE / name / "table.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(cols) + ["y", "sd"])
        for i in range(len(y)):
            w.writerow([repr(float(cols[c][i])) for c in cols] + [repr(float(y[i])), repr(float(sd[i]))])


# 1. stage-A-like: columns of very different scale (N s, N s, m^2/s), heteroscedastic rows
n = 300
A = np.column_stack([1500 * rng.normal(0, 3, n), 1500 * 9.8 * rng.uniform(5, 15, n), rng.uniform(50, 3000, n)])
p_true = np.array([1.1, 0.01, 0.74])
sd = 50 + 0.02 * np.abs(A @ p_true)
y = A @ p_true + rng.normal(0, 1, n) * sd
write("lsq_weighted_scaled_columns", A, y, sd)
Aw, yw = A / sd[:, None], y / sd
p = np.linalg.lstsq(Aw, yw, rcond=None)[0]
se = np.sqrt(np.diag(np.linalg.inv(Aw.T @ Aw)))
print("weighted:", list(p), list(se), "J", float(np.sum((yw - Aw @ p) ** 2)))

# 2. a bound that binds: the unconstrained optimum has p1 < 0
n = 80
A = np.column_stack([np.ones(n), rng.uniform(0, 1, n), rng.uniform(0, 1, n)])
sd = np.full(n, 0.1)
y = A @ np.array([1.0, -0.3, 0.5]) + rng.normal(0, 0.1, n)
write("lsq_bound_active", A, y, sd)
unb = np.linalg.lstsq(A / sd[:, None], y / sd, rcond=None)[0]
res = optimize.lsq_linear(A / sd[:, None], y / sd, bounds=([-np.inf, 0.0, 0.0], np.inf), tol=1e-14, method="bvls")
print("bound: unconstrained", list(unb), "bounded", list(res.x))

# 3. exactly collinear columns: a2 = 2 a0 + a1
n = 50
a0, a1 = rng.normal(size=n), rng.normal(size=n)
A = np.column_stack([a0, a1, 2 * a0 + a1])
write("lsq_collinear_unidentifiable", A, A @ [1.0, 1.0, 1.0] + rng.normal(0, 0.1, n), np.full(n, 0.1))
print("collinear: rank", np.linalg.matrix_rank(A))

# 4. Huber with outliers: scipy's huber loss with f_scale = M is the same function as cvxpy's huber(x, M)
n = 200
A = np.column_stack([np.ones(n), rng.uniform(-1, 1, n)])
sd = np.full(n, 0.5)
y = A @ [2.0, 3.0] + rng.normal(0, 0.5, n)
y[:10] += 15.0  # ten gross errors
write("lsq_huber_outliers", A, y, sd)
M = 1.345
ref = optimize.least_squares(lambda q: (y - A @ q) / sd, x0=[0.0, 0.0], loss="huber", f_scale=M,
                             xtol=1e-15, ftol=1e-15, gtol=1e-15)
ls = np.linalg.lstsq(A, y, rcond=None)[0]
print("huber:", list(ref.x), "plain LS (dragged by the outliers):", list(ls))
