# KUKA iiwa pick and place with obstacles (seed paper Sec. VI, Figure 6), pybullet, protocol v1.
# Conditions: home, noise_0.05, noise_0.1, obstacle_static, obstacle_moving (8 seeded runs each).
name: iiwa
condition: home
n_episodes: 8
n_demos: 1                  # demonstrations per field (1 = the nominal one, as in the paper; up to 3)
control_rate: 50            # Hz, joint velocity control (paper: 50 Hz)
physics_rate: 250           # Hz; must be a multiple of control_rate (5 substeps)
stop_speed: 0.01            # rad/s: a phase ends when |qdot| falls below this ...
stop_gate: 0.5              # s: ... but not before this far into the phase
max_duration_factor: 3.0    # a phase is cut (not converged) after 3x its demonstration's duration
goal_tolerance: 0.02        # rad (Euclidean joint error): a stopped phase this close counts as at its goal (AtGoal)
brake_margin: 0.05          # rad: emergency brake this close to a joint limit
joint_speed_limits: null    # rad/s per joint; null = the URDF's
grasp_tolerance: 0.03       # m: tool point to cube centre for the virtual gripper to grasp
settle_time: 1.0            # s simulated after the release
noise: null                 # start-noise half-width override (null: from condition)
obstacle_radius: 0.05       # m
obstacle_center: [0.65, 0.2, 0.40]   # static sphere: cuts 2.1 cm into the place demonstration's arm, 17.7 cm from the pick's
moving_center: [0.65, 0.2, 0.40]     # moving sphere: middle of its pass
obstacle_direction: [1.0, 0.0, 0.0]  # across the place path
obstacle_speed: 0.2         # m/s: the moving sphere crosses the place path once, in a straight pass ...
obstacle_travel: 0.8        # m: ... this long, centred on moving_center (resting at its ends)
crossing_window: [7.0, 11.0]  # s: episode time of passing moving_center, drawn per episode (seeded)
# modulation f~ = f + alpha h, h = sum_c sum_{j in IK(c)} (x - j) / |x - j|^r; alpha refers to
# this r, this map grid and voxel size (the map's density scales h)
alpha: 2.0e-8
r: 10.0
modulation_margin: 0.05     # m: obstacle voxels = voxel centres within radius + margin
map_step: 0.2               # rad: joints 1-4 on a 0.2 rad grid -> 30 x 21 x 30 x 21 = 396,900 configs
map_joints: [1, 2, 3, 4]    # 1-based; joints 5-7 held at home
voxel_size: 0.05            # m
point_spacing: 0.025        # m: link-volume sampling
cache_dir: null             # null: $LFDBENCH_CACHE or ~/.cache/lfdbench
demo_file: null             # null: lfdbench/data/iiwa_demos_v1.npz
