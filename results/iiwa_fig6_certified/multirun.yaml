hydra:
  run:
    dir: ${lfd_output_dir:}/${lfd_job_id:}
  sweep:
    dir: ${lfd_output_dir:}
    subdir: ${lfd_job_id:}
  launcher:
    _target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
  sweeper:
    _target_: hydra_plugins.lfdbench_launcher.sweeper.CheckedSweeper
    max_batch_size: null
    params:
      task.condition: home,noise_0.05,noise_0.1,obstacle_static,obstacle_moving
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
      file:
        class: logging.FileHandler
        formatter: simple
        filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    root:
      level: INFO
      handlers:
      - console
      - file
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks:
    sweep_report:
      _target_: lfdbench.hydra_callbacks.SweepReport
  output_subdir: .hydra
  overrides:
    hydra: []
    task:
    - +experiment=iiwa_fig6_certified
    - output_root=/work/runs/r11/iiwa_fig6_certified
    - progress=false
  job:
    name: app
    chdir: false
    override_dirname: +experiment=iiwa_fig6_certified,output_root=/work/runs/r11/iiwa_fig6_certified,progress=false
    id: ???
    num: ???
    config_name: config
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/main
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: lfdbench.conf
      schema: pkg
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      experiment: iiwa_fig6_certified
      task: iiwa
      method: cvfp
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: lfdbench
      hydra/launcher: basic
      hydra/output: default
  verbose: false
method:
  name: cvfp
  degree: 2
  tau: 0.3
  metric: null
  solver: CLARABEL
  solver_options: null
  formulation: auto
  path_degree: 1
  path_pieces: null
  path_tol: 0.02
  goal_equilibrium: true
  ridge: 1.0e-06
  tau_margin: 0.01
  tube_radius: null
  lyapunov: null
  lyapunov_rate: 0.01
task:
  name: iiwa
  condition: home
  n_episodes: 8
  n_demos: 3
  control_rate: 50
  physics_rate: 250
  stop_speed: 0.005
  stop_gate: 0.5
  max_duration_factor: 3.0
  goal_tolerance: 0.02
  brake_margin: 0.05
  joint_speed_limits: null
  grasp_tolerance: 0.03
  settle_time: 1.0
  noise: null
  obstacle_radius: 0.05
  obstacle_center:
  - 0.65
  - 0.2
  - 0.4
  moving_center:
  - 0.65
  - 0.2
  - 0.4
  obstacle_direction:
  - 1.0
  - 0.0
  - 0.0
  obstacle_speed: 0.2
  obstacle_travel: 0.8
  crossing_window:
  - 7.0
  - 11.0
  alpha: 2.0e-08
  r: 10.0
  modulation_margin: 0.05
  map_step: 0.2
  map_joints:
  - 1
  - 2
  - 3
  - 4
  voxel_size: 0.05
  point_spacing: 0.025
  cache_dir: null
  demo_file: null
seed: 0
integrator:
  method: RK45
  rtol: 1.0e-06
  atol: 1.0e-06
  windows: 30
  max_evals: 2000
  fallback: bdf
  fallback_max_evals: 10000
  fallback_tol_factor: 0.001
name: iiwa_fig6_certified
output_root: /work/runs/r11/iiwa_fig6_certified
force: false
retry_failed: false
timeout_s: 1800
figures: true
save_rollouts: true
progress: false
