"""A sweep's results in a notebook: the example docs/analysis.md shows (a test runs it)."""

from mixfs_torch.analysis import load

df = load("outputs/multirun/alpha")  # a row per job, run and episode, every job with its status
print(df.groupby("status")["job"].nunique())  # how many jobs are complete, stopped, failed, ...

done = df[df["status"] == "complete"]
# a run's AUC: its mean return over all episodes; a run that several jobs hold (the same seed and
# run index) is their mean, counted once, as the tables count it
per_run = (done.groupby(["alpha", "seed", "run", "episode"])["return"].mean()
           .groupby(["alpha", "seed", "run"]).mean())
print(per_run.groupby("alpha").agg(["mean", "count"]))
# seaborn.relplot(data=done, x="episode", y="return", hue="alpha", kind="line")
