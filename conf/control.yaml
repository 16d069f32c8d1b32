# Learning to control a task, every run at once: Figs. 4 and 5 on the maze, and any other task.
#   python -m mixfs_torch.control                           # Dyna-MG(MixFS) in the maze, 25 runs, 300 episodes
#   python -m mixfs_torch.control env=mountain_car          # Mountain Car (a batched twin)
#   python -m mixfs_torch.control env=gym env.id=Acrobot-v1 env.features.n_per_axis=3  # any Gymnasium env, through the bridge
#   python -m mixfs_torch.control planner=none              # Q(0)-learning
#   python -m mixfs_torch.control -m experiment=fig4        # the three agents of Fig. 4
# python -m mixfs_torch.navigate is the same app under the maze's name (conf/navigate.yaml).
defaults:
  # the types of every key (mixfs_torch/schema.py), then the values below
  - control_schema
  - _self_
  - planner: dyna_mg
  - model: mixfs
  - env: maze2d      # maze2d | mountain_car | gym
  # optimizer=sgd|adam|rmsprop: the autograd rule's optimizer with its settings (into model)
  - optimizer: null
  # agent=q0|dyna_simple|dyna_mixfs|dyna_mixfs_autograd|dyna_mixfs3|dyna_random_simple|
  #       dyna_random_mixfs picks planner and model together
  - agent: null
  # the output folders, job names and logging both apps share
  - hydra: default
  # last, so that a preset overrides everything above it
  - experiment: null

runs: 25            # independent runs, batched as one tensor program
episodes: 300       # per run (the paper does not say)
seed: 0
first_run: 0        # run r draws from the streams of (seed, first_run + r)
device: cpu         # cpu | cuda | cuda:N
dtype: float64      # float64 | float32
threads: 1          # torch's intra-op threads and the compiled kernels' (they split the runs); 1: small
                    # tensors gain nothing from more, and two jobs at once beat one job on two threads;
                    # null: torch's own default (its count before any job set one: the cores, or
                    # $OMP_NUM_THREADS) and one thread for the kernels, in every job of a process
kernels: compiled   # compiled: the step's compiled kernels on the CPU (built on first use; without
                    # a C compiler, or on a GPU, the torch path) | torch: the torch code alone

# section 5.1
gamma: 0.9
alpha: 0.1          # Q(0), the dynamics model and the reward model
tau: 0.1            # Boltzmann temperature
n_plan: 5           # pops per real step (0: Q(0)-learning)
th1: 0.2
th2: 0.3

# section 5.3: embed known rewards into the reward model (Dyna agents only)
reward_sources: false
sources:
  states: [[0.75, 0.0]]   # the goal centre
  rewards: [1.0]
  seed_queue: true        # queue each source's largest feature ...
  priority: null          # ... with this priority (null: |R_i|)

tensorboard: true
per_run_curves: true   # TensorBoard: each run's curve beside the mean
log_every: 200         # batched steps between the speed, planner and model scalars
image_every: 50        # episodes (of the slowest run) between pictures of run 0's value function
                       # (images/value_function, also at the end; 0: none), and of run 0's
                       # transition-matrix error (images/model_error)
model_error_every: 10  # episodes (of the slowest run) between the planner's matrix error against
                       # the task (model/matrix_error, model/matrix_error_visited; also at the end;
                       # 0: none)
checkpoint_every: 50   # episodes (of the slowest run) between checkpoints; also on SIGINT/SIGTERM
guard_every: 32        # batched steps between two looks of the numerical guard (it also looks
                       # before anything is written, and a hit is replayed to its exact step)
last_episodes: 20      # the window of the "last episodes" summaries (the app's, the analysis')
progress_every: 50     # without a terminal (nohup, Slurm, joblib): a log line every this many
                       # episodes (of the slowest run); on a terminal, a progress bar
progress_seconds: 30   # and, on a terminal or not, a line every this many seconds of wall time:
                       # the steps per second and about how long is left (0: none)
keep_checkpoint: true  # a finished job keeps checkpoint.pt (false: removes it at the end)
on_nonfinite: stop     # a run's parameters became NaN/inf: stop (after saving) | drop that run
resume: null           # auto: continue (or skip, or start) each job in its own folder;
                       # a job folder: continue that job from its checkpoint, in that folder
resume_code: refuse    # a resumed job whose model's or planner's code changed since its
                       # checkpoint (a class of one's own edited): refuse | continue with it
