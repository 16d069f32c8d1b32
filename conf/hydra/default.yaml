# What both apps ask of Hydra, in one place (the primary configs list it in their defaults).
run:
  dir: outputs/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: outputs/multirun/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
  # <overrides but seed>/seed=N: the seeds of one setting side by side. The leading ./
  # keeps a sweep over seeds alone (no other overrides) inside the sweep dir.
  subdir: ./${hydra.job.override_dirname}/seed=${seed}
job:
  chdir: false
  config:
    override_dirname:
      kv_sep: "="
      item_sep: ","
      # only the seed, which the subdir adds itself, and resume and resume_code, which
      # continue a job in its own folder: a key left out here would make two jobs that differ
      # only in it (experiment=fig4,fig5) share one folder
      exclude_keys: [seed, resume, resume_code]
job_logging:
  handlers:
    console:
      stream: ext://sys.stderr   # logs on stderr; stdout carries the job's summary
callbacks:
  # every job of a sweep composed and checked before the first starts: one refused job refuses
  # the whole sweep (exit 2, a line per refused job, no folder made); --check stops after it
  sweep_check:
    _target_: mixfs_torch.preflight.SweepCheck
  # SIGINT / SIGTERM stop a whole sweep: the running jobs checkpoint, none starts after, and the
  # launching process prints the command that continues it (resume=auto)
  sweep_stop:
    _target_: mixfs_torch.app.SweepStop
help:
  # the groups and options this app takes (Hydra's own list names every file of conf/, the
  # other apps' options and the schemas among them)
  template: |-
    ${hydra.help.header}
    == Configuration groups ==
    Compose your configuration from those groups (group=option)

    ${mixfs.groups:${hydra.job.config_name}}


    == Config ==
    Override any key below (key=value)

    $CONFIG


    ${hydra.help.footer}
