app_name: egac.train

header: |
  ${hydra.help.app_name}: train a learner on the airborne robotic arm tracking task.

  Usage:
    python -m egac.train +algo=<name> [key=value ...]
    python -m egac.train -m +algo=<name> seed=0,1,2 [key=a,b ...]   (a sweep)
    python -m egac.train +algo=<name> resume=<run dir or checkpoint>   (a new run dir;
        add hydra.run.dir=<that run dir> to continue in place)

  Outputs go to the run directory (outputs/<date>/<time>, or multirun/<date>/<time>/<overrides>):
  TensorBoard events, episodes.csv, checkpoints/.

footer: |
  Use --cfg job to print the composed config, --hydra-help for Hydra's own flags.

template: |
  ${hydra.help.header}
  == Configuration groups ==
  Choose one of each with group=option (algo has no default: +algo=option)

  $APP_CONFIG_GROUPS

  == Config ==
  Override anything in the config (foo.bar=value)

  $CONFIG

  ${hydra.help.footer}
