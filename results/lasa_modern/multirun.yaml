hydra:
  run:
    dir: ${lfd_output_dir:}/${lfd_job_id:}
  sweep:
    dir: ${lfd_output_dir:}
    subdir: ${lfd_job_id:}
  launcher:
    _target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
    n_jobs: 2
    backend: loky
    prefer: processes
    require: null
    verbose: 0
    timeout: null
    pre_dispatch: 2*n_jobs
    batch_size: auto
    temp_folder: null
    max_nbytes: null
    mmap_mode: r
  sweeper:
    _target_: hydra_plugins.lfdbench_launcher.sweeper.CheckedSweeper
    max_batch_size: null
    params:
      method: vfp,cvfp,dmp
      task.shape: Angle,BendedLine,CShape,DoubleBendedLine,GShape,JShape,JShape_2,Khamesh,LShape,Leaf_1,Leaf_2,Line,Multi_Models_1,Multi_Models_2,Multi_Models_3,Multi_Models_4,NShape,PShape,RShape,Saeghe,Sharpc,Sine,Snake,Spoon,Sshape,Trapezoid,WShape,Worm,Zshape,heee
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
    - +experiment=lasa_modern_unseeded
    - method=dmp
    - output_root=/work/runs/r11n
    - progress=false
  job:
    name: app
    chdir: false
    override_dirname: +experiment=lasa_modern_unseeded,method=dmp,output_root=/work/runs/r11n,progress=false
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
      experiment: lasa_modern_unseeded
      task: lasa
      method: dmp
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: lfdbench
      hydra/launcher: local_parallel
      hydra/output: default
  verbose: false
method:
  name: dmp
  n_basis: 25
  alpha_z: 25.0
  beta_z: null
  alpha_s: null
  width_factor: 0.55
  regression: lwr
  amplitude_scaling: goal_offset
  demo_index: 0
  rtol: 1.0e-08
  atol: 1.0e-08
task:
  name: lasa
  shape: Angle
  train:
  - 1
  - 2
  - 3
  - 4
  test:
  - 5
  - 6
  - 7
  goal_radius: 1.0
  horizon_factor: 30.0
  grid_per_axis: 4
  divergence_factor: 1000.0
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
name: lasa_modern
output_root: /work/runs/r11n
force: false
retry_failed: false
timeout_s: 1800
figures: true
save_rollouts: true
progress: false
