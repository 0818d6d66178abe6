# CVF-P (El Khadir, Varley, Sindhwani 2019): the paper's Table 1 settings (degree 5, tau 1, M = I)
name: cvfp
degree: 5
tau: 1.0
metric: null            # null = identity; else a constant SPD matrix as a nested list
solver: CLARABEL        # or SCS (the paper's), MOSEK when installed
solver_options: null    # e.g. {max_iters: 2500} for SCS
formulation: auto       # direct (own conic data) for CLARABEL/SCS; cvxpy for the others
path_degree: 1          # linear pieces in time: the smallest Gram blocks (see benchmarks/bench_cvfp.py)
path_pieces: null       # null: fewest pieces with max position error <= path_tol * extent
path_tol: 0.02          # 2 % of the data extent (about 1 mm on Angle)
goal_equilibrium: true  # no constant term: f(goal = origin) = 0
ridge: 0.0             # 0: the paper's loss; e.g. 1e-6 breaks ties where the data leave f free
tau_margin: 0.0        # solve for (1 + tau_margin) tau, certify tau: room for SCS's residuals
