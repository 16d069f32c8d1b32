# Fig. 2: how accurately a dynamics model predicts the next feature vector (section 4).
#   python -m mixfs_torch.accuracy                        # MixFS, 10 runs, N_smp1 = 10..2000
#   python -m mixfs_torch.accuracy model=simple runs=3
#   python -m mixfs_torch.accuracy -m experiment=fig2     # Simple, MixFS, MixFS-autograd
defaults:
  # the types of every key (mixfs_torch/schema.py), then the values below
  - accuracy_schema
  - _self_
  - model: mixfs
  - env: line1d
  # optimizer=sgd|adam|rmsprop: the autograd rule's optimizer with its settings (into model)
  - optimizer: null
  # the output folders, job names and logging both apps share
  - hydra: default
  # last, so that a preset overrides everything above it
  - experiment: null

runs: 10            # independent runs, batched as one tensor program
seed: 0
first_run: 0        # run r draws from the streams of (seed, first_run + r)
alpha: 0.1          # step size of every on-line update
n_samples: ${mixfs.range:10,2000,10}   # the N_smp1 at which every run is evaluated
device: cpu         # cpu | cuda | cuda:N
dtype: float64      # float64 | float32
threads: 1          # torch's intra-op threads and the compiled kernels' (they split the runs); 1: small
                    # tensors gain nothing from more, and two jobs at once beat one job on two threads;
                    # null: torch's own default (its count before any job set one: the cores, or
                    # $OMP_NUM_THREADS) and one thread for the kernels, in every job of a process
kernels: compiled   # compiled: the step's compiled kernels on the CPU (built on first use; without
                    # a C compiler, or on a GPU, the torch path) | torch: the torch code alone
tensorboard: true
per_run_curves: true   # TensorBoard: each run's curve beside the mean
