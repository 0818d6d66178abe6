# Why our Table 1 numbers differ from the paper's by more than 25 %. Hand-written; the
# report (lfdbench report) attaches each text to the generated difference it explains.
# Keys: "<Method>/<Metric>" or "*/<Metric>" for every method; "_notes" is printed always.

_notes: >-
  The LASA protocol 1.1 (tasks/lasa/PROTOCOL.md) is followed where it and the paper differ: the
  trajectory and velocity errors average over the N_i samples of each demonstration (the paper's
  formula writes 1/T_i), DurationToGoal and GridDuration are measured on rollouts to 30 T that stop
  at the 1 mm ball, GridDTWD is the plain sum of Euclidean costs along the optimal warping path with
  rollouts sampled at the demonstration's time step (printed in units of 1e4 as in the paper), and
  the grid is the 4x4 grid over demonstration 1's bounding box (the paper: "16 random positions on a
  grid enclosing the demonstrations"). Settings the paper does not state are recorded per run in
  run.json (method.choices). VF-P, which the paper's Table 1 does not list, is shown for
  comparison. DivergedRollouts counts the 30 rollouts of a run that stopped as diverged, non-finite
  or stalled; under protocol 1.1 such a rollout keeps every sample it integrated inside the bound
  (protocol_1.1_changes.md lists every number that moved from the protocol 1.0 records).

"*/TrainingTime":
  always: true
  text: >-
    Wall-clock fit time on {machine} with our implementation; the paper's hardware and
    implementations are not stated, so times are comparable only in order of magnitude.
    Medians over repeated fits are in results/benchmarks/.
"*/IntegrationSpeed":
  always: true
  text: >-
    Wall-clock seconds of one reproduction rollout on {machine} with our harness integrator
    (RK45, rtol 1e-6, atol 1e-6, and BDF for stiff stretches: for the fields given as compiled
    functions, VF-P's and CVF-P's polynomials and SEDS's and CLF-DM's GMR fields, the compiled
    kernels that follow scipy's algorithms; DMP integrates its own responses), not the paper's
    (unstated) implementation; comparable only in order of magnitude.

"DMP/TrainingTrajectoryError": &dmp_repro >-
  Our DMP follows the paper's equations exactly (Ijspeert et al. 2013 with the (g - y0) scaling,
  alpha_z = 25, beta_z = 6.25, 25 basis functions) and is trained on demonstration 1 only, as the
  paper says DMPs must be. On Angle every demonstration starts within about 3 mm of the goal in
  x2 and the sign of that offset changes between demonstrations, so the (g - y0) factor shrinks
  or flips the learned x2 motion from every other start; errors on the other demonstrations are
  therefore large. With amplitude_scaling=none (recorded as a DMP option) train and test errors
  drop to about 6.7 mm. The paper does not state its DMP variant, basis count or training
  demonstration.
"DMP/TrainingVelocityError": *dmp_repro
"DMP/TestTrajectoryError": *dmp_repro
"DMP/TestVelocityError": *dmp_repro
"DMP/NumberReachedGoal": &dmp_goal >-
  A DMP with these equations always converges to its goal (a critically damped spring with a
  decaying phase), so 7/7 and 16/16 reach the 1 mm ball within 30 T. The paper's 0/7 and 6 % cannot
  come from these equations; they suggest the paper's DMP was not run past T or had no goal
  attractor. We report what the stated equations do.
"DMP/GridFractionReachedGoal": *dmp_goal
"DMP/GridDistanceToGoal": *dmp_goal
"DMP/GridDuration": *dmp_goal
"DMP/GridDTWD": >-
  Grid rollouts of the DMP replay the (g - y0)-scaled forcing term from starts far from
  demonstration 1, producing large loops that are far from every demonstration; the DTW sum over
  the samples of these paths is therefore large. See the DMP reproduction note.

"SEDS/TrainingTrajectoryError": &seds_var >-
  SEDS is non-convex and its result depends on K, the initialisation and the seed; the paper does
  not state them. We use K = 6, k-means + EM initialisation (seed 0), the MSE objective (the
  original code's default) and a stability-preserving parametrisation; over K = 5..7 and seeds
  0..2 our test error ranges from 4.3 to 26 mm (results/benchmarks/baselines_fit.md), so
  differences of this size are within SEDS's own spread.
"SEDS/DistanceToGoal": >-
  Our SEDS rollouts arrive at the goal by T (DistanceToGoal 0.2 mm), which the paper's SEDS did
  not (3.2 mm); SEDS's speed profile depends on K and the fitted covariances (see the SEDS
  reproduction note), which the paper does not state.
"SEDS/DurationToGoal": &seds_speed >-
  Our SEDS fit converges faster near the goal than the paper's; with the MSE objective the
  fitted mixture reproduces the demonstrations' arrival speed, and the time to the 1 mm ball
  depends on K and the seed, which the paper does not state.
"SEDS/GridDuration": *seds_speed

"CLFDM/TrainingTrajectoryError": &clf_repro >-
  CLFDM's reproduction errors come from its GMR base field (the Lyapunov correction changes them
  by under 0.3 mm); they vary strongly with K and the EM seed (K = 6: test error 24.8 mm; K = 10,
  our default from a public port, 6.8 mm). The paper does not state K.
"CLFDM/TestTrajectoryError": *clf_repro
"CLFDM/DistanceToGoal": *clf_repro
"CLFDM/DurationToGoal": &clf_slow >-
  Some grid starts are sent outside the data by the GMR base field and return at the correction's
  minimum speed rho0 = 1 mm/s (the original code's value, rho in the code's form), which lengthens
  the time to the goal and makes the DTW sum over these long paths large; with rho0 = 5 GridDuration
  falls to 4.1 s and GridDTWD to 2.7e4 (results/benchmarks/clfdm_fit.md).
"CLFDM/GridDuration": *clf_slow
"CLFDM/GridDTWD": *clf_slow

"CVF-P/TrainingTrajectoryError": &cvfp_repro >-
  Our CVF-P solves the paper's LSPC-SOS program exactly for our path model (certificate verified:
  SOS identity residual ~1e-9, certified rate 0.999999994 tau), so the field is the globally
  optimal degree-5 field for these paths; the difference must come from choices the paper does not
  state. We fit each demonstration by linear pieces in time within ~1 mm, keep f(0) = 0 so that
  the goal is an equilibrium (with a constant term f(0) = (-6.4, 3.8) mm/s and 0/7 reach the goal)
  and scale space uniformly (which leaves contraction with M = I unchanged). Quadratic or cubic
  pieces and tighter path tolerances change the reproduction errors by well under 1 mm
  (results/benchmarks/cvfp_fit.md). With tau = 1 the program forces contraction at rate 1/s along
  all four demonstrations, and the optimal such field rounds the Angle's corner (field.png).
"CVF-P/TrainingVelocityError": *cvfp_repro
"CVF-P/TestTrajectoryError": *cvfp_repro
"CVF-P/TestVelocityError": *cvfp_repro
"CVF-P/DistanceToGoal": &cvfp_slow >-
  Our CVF-P field approaches the goal more slowly than the demonstrations in the last part of
  the motion (it rounds the corner and then decays at the contraction rate), so at T it is still a
  few mm from the goal and needs longer to enter the 1 mm ball; see the reproduction note for the
  unstated choices that shape the field.
"CVF-P/DurationToGoal": *cvfp_slow
"CVF-P/GridDuration": *cvfp_slow
"CVF-P/GridDTWD": >-
  Lower (better) than the paper's: our grid rollouts join the demonstrations' path quickly
  (grid_rollouts.png). The DTW sum depends on the sampling (ours: the demonstration's time step,
  as the protocol says), which the paper does not state.
