hydra:
  run:
    dir: results/simple_tag/authors_setting_1e6/mappo_radius_gnn_global
  sweep:
    dir: multirun/simple_tag_3v3/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:runtime.choices.algorithm}_${hydra:runtime.choices.model}
  launcher:
    _target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params:
      algorithm: mappo,maddpg
      model: attention_gain,layers/mlp_3x256,layers/radius_gnn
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
  mode: RUN
  searchpath: []
  callbacks: {}
  output_subdir: .hydra
  overrides:
    hydra:
    - hydra.mode=RUN
    - hydra.run.dir=results/simple_tag/authors_setting_1e6/mappo_radius_gnn_global
    task:
    - +sweep=simple_tag_3v3
    - algorithm=mappo
    - algorithm.scale_mapping=bounded_sigmoid_1.0_2.0
    - task.shape_agent_rew=false
    - task.shape_adversary_rew=false
    - task.full_observation_teams=[pursuer,evader]
    - experiment.max_n_frames=1000000
    - experiment.keep_checkpoints_num=2
    - model=layers/radius_gnn
  job:
    name: run
    chdir: null
    override_dirname: +sweep=simple_tag_3v3,algorithm.scale_mapping=bounded_sigmoid_1.0_2.0,algorithm=mappo,experiment.keep_checkpoints_num=2,experiment.max_n_frames=1000000,model=layers/radius_gnn,task.full_observation_teams=[pursuer,evader],task.shape_adversary_rew=false,task.shape_agent_rew=false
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
    - path: /work/main/.venv/lib/python3.11/site-packages/benchmarl/conf
      schema: file
      provider: main
    - path: benchmarl_gaingain.conf
      schema: pkg
      provider: benchmarl-gaingain
    - path: ''
      schema: structured
      provider: schema
    output_dir: /work/main/results/simple_tag/authors_setting_1e6/mappo_radius_gnn_global
    choices:
      sweep: simple_tag_3v3
      model@critic_model: layers/mlp
      model: layers/radius_gnn
      task: gaingain/simple_tag_3v3
      algorithm: mappo
      experiment: base_experiment
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: basic
      hydra/output: default
  verbose: false
