"""The analysis on sweeps whose agents differ by their code, and on sweeps in any state.

The jobs' ``metrics.json`` files are written here by hand, as the apps write them with the
identity of each part's code (``model_class``, ``model_source``, ``model_file``, the same for
the planner) or, for an older file, without it. Every run returns a constant, so each number a
table prints is worked out here by hand: a run's AUC is its constant, a setting's mean the mean
of its runs' constants, and the 95% percentile-bootstrap interval of two runs is exactly
``[lower, higher]`` (a resample of two is either run twice with probability 1/4 each, above
2.5%), of two equal differences the difference itself.
"""

from __future__ import annotations

import ast
import hashlib
import json
from pathlib import Path

import helpers
import pytest

from mixfs_torch.analysis import data, jobs, load, sweeps

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

EPISODES = 10
PACKAGE_MIXFS = "mixfs_torch.models.mixfs.MixFS"
PACKAGE_SIMPLE = "mixfs_torch.models.simple.SimpleDynamics"
DYNA_MG = "mixfs_torch.agent.dyna_mg.DynaMG"
CLIP = "my_models.ClipMixFS"
SOURCE = hashlib.sha256(b"class ClipMixFS(MixFS): ...").hexdigest()
TASK = {"env": "maze2d", "map": "wall"}


def code(part: str, cls: str | None, source: str | None = None) -> dict:
    """A part's code fields as the job records them: a package class has no source or file."""
    file = None if source is None else f"/home/me/{cls.rsplit('.', 1)[0].replace('.', '/')}.py"
    return {f"{part}_class": cls, f"{part}_source": source, f"{part}_file": file}


def dyna(model_class: str = PACKAGE_MIXFS, source: str | None = None, model: str = "mixfs",
         rule: str | None = "two_step", sources: bool = False) -> dict:
    """Dyna-MG with a model of ``model_class`` (its ``identity()`` says ``model``)."""
    return {"planner": "dyna_mg", "model": model, "update_rule": rule, "reward_sources": sources,
            **code("planner", DYNA_MG), **code("model", model_class, source)}


Q0 = {"planner": "none", "model": None, "update_rule": None, "reward_sources": False,
      **code("planner", None), **code("model", None)}
SIMPLE = dyna(PACKAGE_SIMPLE, model="simple", rule=None)


def control_job(folder: Path, values: list[float], overrides: list[str], agent: dict,
                seed: int = 0, **config) -> Path:
    """A complete control job whose run ``r`` returns ``values[r]`` in every episode; its
    config's ``model._target_`` is its override's, else its model's class."""
    folder.mkdir(parents=True)
    target = {"dyna_mg": "mixfs_torch.agent.DynaMG"}.get(agent["planner"])
    model = next((o.split("=", 1)[1] for o in overrides if o.startswith("model._target_=")),
                 agent["model_class"])
    (folder / "metrics.json").write_text(json.dumps({
        "status": "complete", "agent": agent, "task": TASK,
        "returns": [[v] * EPISODES for v in values], "runs_kept": list(range(len(values))),
        "dropped_runs": [], "overrides": overrides,
        "config": {"seed": seed, "first_run": 0, "runs": len(values), "episodes": EPISODES,
                   "last_episodes": 5, "reward_sources": agent["reward_sources"],
                   "planner": {"_target_": target},
                   "model": {"_target_": model, "alpha": 0.1}, **config}}))
    return folder


def accuracy_job(folder: Path, values: list[float], overrides: list[str], model_class: str,
                 rule: str = "two_step", source: str | None = None) -> Path:
    """A complete accuracy job whose run ``r`` has RMS ``values[r]`` at every N_smp1."""
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text(json.dumps({
        "model": "mixfs", "update_rule": rule, **code("model", model_class, source),
        "task": {"env": "line1d"}, "n_samples": [10, 100, 500, 2000],
        "rms_runs": [[v] * 4 for v in values], "overrides": overrides,
        "config": {"seed": 0, "first_run": 0, "runs": len(values),
                   "model": {"_target_": model_class, "update_rule": rule}}}))
    return folder


def truncated(folder: Path, overrides: list[str]) -> Path:
    """A job whose ``metrics.json`` was cut off halfway, beside Hydra's record of its
    overrides."""
    control_job(folder, [0.5, 0.5], overrides, dyna())
    text = (folder / "metrics.json").read_text()
    (folder / "metrics.json").write_text(text[: len(text) // 2])
    (folder / ".hydra").mkdir()
    (folder / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    return folder


def run(verb: str, *argv) -> tuple[int, str, str]:
    """``python -m mixfs_torch.analysis VERB ARGV`` in this process: status, out, err."""
    done = helpers.run_main("analysis.cli", verb, *map(str, argv))
    return done.returncode, done.stdout, done.stderr


def table(out: str) -> list[list[str]]:
    """The cells of the body rows of the first Markdown table in ``out``."""
    lines, found = out.splitlines(), []
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        found.append([c.strip() for c in line.strip("|").split("|")])
    return found


@pytest.fixture
def classes(tmp_path) -> Path:
    """``-m model._target_=mixfs_torch.models.MixFS,my_models.ClipMixFS``: both jobs' models
    say ``model: mixfs``; MixFS's runs return 0.2 and 0.4, ClipMixFS's 0.6 and 0.8."""
    root = tmp_path / "classes"
    control_job(root / "model._target_=mixfs_torch.models.MixFS" / "seed=0", [0.2, 0.4],
                ["model._target_=mixfs_torch.models.MixFS"], dyna())
    control_job(root / f"model._target_={CLIP}" / "seed=0", [0.6, 0.8],
                [f"model._target_={CLIP}"], dyna(CLIP, SOURCE))
    return root


# --- a class and its subclass: two agents, in the frame and in every table ------------------------

def test_the_frame_holds_the_classes_the_labels_and_the_settings(classes):
    df = load(classes)
    assert len(df) == 2 * 2 * EPISODES
    by_job = df.drop_duplicates("job").set_index("job")
    assert by_job["label"].tolist() == ["Dyna-MG(MixFS)", "Dyna-MG(ClipMixFS)"]
    # the two differ in their class alone, which says them: the settings are the labels
    assert by_job["setting"].tolist() == ["Dyna-MG(MixFS)", "Dyna-MG(ClipMixFS)"]
    assert by_job["agent.model"].tolist() == ["mixfs", "mixfs"]
    assert by_job["agent.model_class"].tolist() == [PACKAGE_MIXFS, CLIP]
    assert by_job["agent.planner_class"].tolist() == [DYNA_MG, DYNA_MG]
    assert by_job["agent.model_source"].tolist()[1] == SOURCE
    assert by_job["agent.model_file"].tolist()[1] == "/home/me/my_models.py"
    assert by_job[["agent.model_source", "agent.model_file"]].iloc[0].isna().all()
    assert by_job["model._target_"].tolist() == ["mixfs_torch.models.MixFS", CLIP]
    # the mean return of each setting: (0.2 + 0.4) / 2 and (0.6 + 0.8) / 2
    means = df.groupby("setting")["return"].mean()
    assert means.to_dict() == pytest.approx({"Dyna-MG(MixFS)": 0.3, "Dyna-MG(ClipMixFS)": 0.7})


@pytest.mark.parametrize("group_by", [[], ["--group-by", "model._target_"],
                                      ["--group-by", "agent.model"]])
def test_the_sweep_table_has_a_row_per_class(classes, group_by):
    status, out, _ = run("sweep", classes, *group_by)
    assert status == 0
    key = group_by[1] if group_by else "model._target_"
    value = {"model._target_": (CLIP, "mixfs_torch.models.MixFS"),
             "agent.model": ("mixfs", "mixfs")}[key]
    assert out.splitlines()[0].split("|")[1].strip() == key
    assert table(out) == [
        [value[0], "Dyna-MG(ClipMixFS)", "2", "0.7000 [0.6000, 0.8000]",
         "0.7000 [0.6000, 0.8000]"],
        [value[1], "Dyna-MG(MixFS)", "2", "0.3000 [0.2000, 0.4000]", "0.3000 [0.2000, 0.4000]"]]


def test_an_old_sweep_without_classes_is_read_as_before(tmp_path, caplog):
    """Before the classes were recorded, the two jobs said the same agent: one row, pooled, with
    the warning that their configs differ."""
    root = tmp_path / "old"
    old = {k: v for k, v in dyna().items() if not k.endswith(("_class", "_source", "_file"))}
    for target, values in (("mixfs_torch.models.MixFS", [0.2, 0.4]), (CLIP, [0.6, 0.8])):
        job = control_job(root / f"model._target_={target}" / "seed=0", values,
                          [f"model._target_={target}"], {**old, "model_class": target})
        metrics = json.loads((job / "metrics.json").read_text())
        del metrics["agent"]["model_class"]
        (job / "metrics.json").write_text(json.dumps(metrics))
    with caplog.at_level("WARNING"):
        status, out, _ = run("sweep", root)
    assert status == 0
    # four runs, two of each seed-0 run index: (0.2 + 0.6) / 2 and (0.4 + 0.8) / 2
    assert table(out) == [["mixfs_torch.models.MixFS / my_models.ClipMixFS", "Dyna-MG(MixFS)",
                           "2", "0.5000 [0.4000, 0.6000]", "0.5000 [0.4000, 0.6000]"]]
    assert "the pooled jobs' configs differ in model._target_" in caplog.text
    assert set(load(root)["agent.model_class"]) == {None}


def test_navigation_has_a_row_per_class(classes):
    status, out, _ = run("navigation", classes, "--table-only")
    assert status == 0
    rows = {r[0]: r[1:] for r in table(out)}
    assert rows == {"Dyna-MG(MixFS)": ["2", "10", "0.3000", "[0.2000, 0.4000]", "0.3000",
                                       "[0.2000, 0.4000]"],
                    "Dyna-MG(ClipMixFS)": ["2", "10", "0.7000", "[0.6000, 0.8000]", "0.7000",
                                           "[0.6000, 0.8000]"]}


def test_compare_pairs_each_class_with_itself(classes, tmp_path):
    """With reward sources MixFS's runs return 0.5 and 0.9 (0.3 and 0.5 more), ClipMixFS's 0.6
    and 1.0 (0.0 and 0.2 more)."""
    second = tmp_path / "sources"
    control_job(second / "model._target_=mixfs_torch.models.MixFS" / "seed=0", [0.5, 0.9],
                ["model._target_=mixfs_torch.models.MixFS"], dyna(sources=True))
    control_job(second / f"model._target_={CLIP}" / "seed=0", [0.6, 1.0],
                [f"model._target_={CLIP}"], dyna(CLIP, SOURCE, sources=True))
    status, out, _ = run("compare", classes, second)
    assert status == 0
    rows = {r[0]: r[1:4] for r in table(out)}
    assert rows == {"Dyna-MG(MixFS)": ["2", "0.4000 [0.3000, 0.5000]", "2/2"],
                    "Dyna-MG(ClipMixFS)": ["2", "0.1000 [0.0000, 0.2000]", "1/2"]}
    # a class that one sweep lacks pairs with nothing, and is named so
    control_job(second / "model._target_=other.Model" / "seed=0", [0.0, 0.0],
                ["model._target_=other.Model"], dyna("other.Model", SOURCE, sources=True))
    status, out, _ = run("compare", classes, second)
    assert status == 0 and len(table(out)) == 2
    assert out.splitlines()[-1] == (f"- {second}: Dyna-MG(Model) + reward sources: in this "
                                    "sweep only, nothing to pair it with")


def test_paired_selects_by_class(classes):
    status, out, _ = run("paired", classes, "--pair", f"agent.model_class={PACKAGE_MIXFS}",
                         f"agent.model_class={CLIP}")
    assert status == 0
    assert out.splitlines()[0] == "## Dyna-MG(MixFS) vs Dyna-MG(ClipMixFS)"
    (auc, _) = table(out)
    # run by run 0.6 - 0.2 and 0.8 - 0.4
    assert auc == ["AUC (mean return, all episodes)", "0.3000 [0.2000, 0.4000]",
                   "0.7000 [0.6000, 0.8000]", "0.4000 [0.4000, 0.4000]", "2/2"]


def test_fig2_has_a_row_per_class(tmp_path):
    """Accuracy jobs name their model's code at their top level: MixFS's RMS 0.2 and 0.4,
    ClipMixFS's 0.1 and 0.3, at every N_smp1."""
    root = tmp_path / "acc"
    accuracy_job(root / "model._target_=mixfs_torch.models.MixFS" / "seed=0", [0.2, 0.4],
                 ["model._target_=mixfs_torch.models.MixFS"], PACKAGE_MIXFS)
    accuracy_job(root / f"model._target_={CLIP}" / "seed=0", [0.1, 0.3],
                 [f"model._target_={CLIP}"], CLIP, source=SOURCE)
    assert load(root).drop_duplicates("job")["label"].tolist() == ["MixFS", "ClipMixFS"]
    status, out, _ = run("fig2", root, "--table-only")
    assert status == 0
    assert {r[0]: r[1:3] for r in table(out)} == {
        "MixFS": ["2", "0.3000 [0.2000, 0.4000]"], "ClipMixFS": ["2", "0.2000 [0.1000, 0.3000]"]}


def test_suite_links_the_packages_mixfs_and_shows_a_subclass_apart(tmp_path):
    """Q(0) 0.1, Simple 0.2, MixFS 0.4 and ClipMixFS 0.9 (with ``model: mixfs``) in both runs:
    MixFS - Simple is 0.2; were ClipMixFS taken for MixFS it would be 0.7."""
    root = tmp_path / "suite"
    for name, agent, value in (("q0", Q0, 0.1), ("dyna_simple", SIMPLE, 0.2),
                               ("dyna_mixfs", dyna(), 0.4), ("clip", dyna(CLIP, SOURCE), 0.9)):
        control_job(root / f"agent={name}" / "seed=0", [value, value], [f"agent={name}"], agent)
    status, out, _ = run("suite", root)
    assert status == 0
    assert {r[0] for r in table(out)} == {"Q(0)", "Dyna-MG(Simple)", "Dyna-MG(MixFS)",
                                          "Dyna-MG(ClipMixFS)"}
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in out.splitlines()
             if line.startswith("| MixFS - Simple ")]
    assert cells[0] == ["MixFS - Simple", "AUC (mean return, all episodes)",
                        "0.2000 [0.2000, 0.2000]", "2/2", "holds"]


def test_ablation_takes_the_packages_mixfs_and_names_a_subclass_under_its_table(tmp_path):
    """Two-step 0.3 and autograd 0.2 (RMS, both runs) of the package's MixFS, and ClipMixFS
    (two-step, 0.1); the maze: two-step 0.2, autograd 0.5, ClipMixFS 0.9, alike with and without
    reward sources."""
    acc, nav = tmp_path / "acc", tmp_path / "nav"
    accuracy_job(acc / "model=mixfs" / "seed=0", [0.3, 0.3], ["model=mixfs"], PACKAGE_MIXFS)
    accuracy_job(acc / "model=mixfs_autograd" / "seed=0", [0.2, 0.2], ["model=mixfs_autograd"],
                 PACKAGE_MIXFS, "autograd")
    accuracy_job(acc / "model=clip" / "seed=0", [0.1, 0.1], ["model=clip"], CLIP,
                 source=SOURCE)
    for sources in (False, True):
        for name, agent, value in (("mixfs", dyna(sources=sources), 0.2),
                                   ("mixfs_autograd", dyna(rule="autograd", sources=sources), 0.5),
                                   ("clip", dyna(CLIP, SOURCE, sources=sources), 0.9)):
            control_job(nav / f"model={name},reward_sources={sources}" / "seed=0", [value] * 2,
                        [f"model={name}", f"reward_sources={sources}"], agent)
    status, out, _ = run("ablation", acc, nav, "--table-only")
    assert status == 0
    rows = {(r[0], r[1]): r[2:] for r in table(out)}
    assert rows["Fig. 2 (1-D)", "RMS at N_smp1 = 10"][:3] == [
        "2 / 2", "0.3000 [0.3000, 0.3000]", "0.2000 [0.2000, 0.2000]"]
    assert rows["Fig. 4 (maze)", "AUC (mean return, all episodes)"][:3] == [
        "2 / 2", "0.2000 [0.2000, 0.2000]", "0.5000 [0.5000, 0.5000]"]
    notes = [line for line in out.splitlines() if line.startswith("- ")]
    # one line for the accuracy sweep's ClipMixFS, one for each of the maze's
    assert len(notes) == 3
    assert all("ClipMixFS" in n and "is not the package's MixFS agent" in n for n in notes)
    assert sum("Dyna-MG(ClipMixFS) + reward sources is not" in n for n in notes) == 1


# --- two classes of one name, one class of two sources ---------------------------------------

def test_two_classes_of_one_name_get_their_import_paths(tmp_path):
    root = tmp_path / "names"
    for module, values in (("a.models", [0.2, 0.4]), ("b.models", [0.6, 0.8])):
        source = hashlib.sha256(module.encode()).hexdigest()
        control_job(root / f"model._target_={module}.ClipMixFS" / "seed=0", values,
                    [f"model._target_={module}.ClipMixFS"],
                    dyna(f"{module}.ClipMixFS", source))
    control_job(root / "model._target_=mixfs_torch.models.MixFS" / "seed=0", [0.0, 0.0],
                ["model._target_=mixfs_torch.models.MixFS"], dyna())
    labels = load(root).drop_duplicates("job")["label"].tolist()
    # MixFS's label is its own: no other agent has it
    assert labels == ["Dyna-MG(a.models.ClipMixFS)", "Dyna-MG(b.models.ClipMixFS)",
                      "Dyna-MG(MixFS)"]
    status, out, _ = run("sweep", root)
    assert status == 0
    assert [r[1:4] for r in table(out)] == [
        ["Dyna-MG(b.models.ClipMixFS)", "2", "0.7000 [0.6000, 0.8000]"],
        ["Dyna-MG(a.models.ClipMixFS)", "2", "0.3000 [0.2000, 0.4000]"],
        ["Dyna-MG(MixFS)", "2", "0.0000 [0.0000, 0.0000]"]]


def test_one_class_of_two_sources_is_two_agents_named_by_their_sources(tmp_path):
    """The user edited ClipMixFS between two jobs: the same import path, two digests."""
    root = tmp_path / "edited"
    digests = [hashlib.sha256(text).hexdigest() for text in (b"before", b"after")]
    for i, (digest, values) in enumerate(zip(digests, ([0.2, 0.4], [0.6, 0.8]), strict=True)):
        control_job(root / f"edit={i}" / "seed=0", values, [f"+edit={i}"], dyna(CLIP, digest))
    df = load(root)
    assert df.drop_duplicates("job")["label"].tolist() == [
        f"Dyna-MG(my_models.ClipMixFS), agent.model_source={d[:12]}" for d in digests]
    status, out, _ = run("navigation", root, "--table-only", "--group-by", "agent.model")
    assert status == 0
    assert {r[0]: r[3] for r in table(out)} == {
        f"Dyna-MG(my_models.ClipMixFS), agent.model_source={digests[0][:12]}": "0.3000",
        f"Dyna-MG(my_models.ClipMixFS), agent.model_source={digests[1][:12]}": "0.7000"}


# --- a sweep in any state ----------------------------------------------------------------------

@pytest.fixture
def broken(tmp_path) -> Path:
    """``-m alpha=0.05,0.1,0.2``: alpha 0.05 and 0.1 complete (runs 0.2, 0.4 and 0.6, 0.8),
    alpha 0.2's ``metrics.json`` cut off halfway."""
    root = tmp_path / "broken"
    control_job(root / "alpha=0.05" / "seed=0", [0.2, 0.4], ["alpha=0.05"], dyna(), alpha=0.05)
    control_job(root / "alpha=0.1" / "seed=0", [0.6, 0.8], ["alpha=0.1"], dyna(), alpha=0.1)
    truncated(root / "alpha=0.2" / "seed=0", ["alpha=0.2"])
    return root


def test_a_truncated_metrics_json_is_unreadable_and_the_rest_is_read(broken):
    df = load(broken)
    by_job = df.drop_duplicates("job").set_index("job")
    assert by_job["status"].tolist() == ["complete", "complete", "unreadable"]
    assert by_job["alpha"].tolist() == [0.05, 0.1, 0.2]  # the last from .hydra/overrides.yaml
    file = broken / "alpha=0.2" / "seed=0" / "metrics.json"
    reason = by_job.loc["alpha=0.2/seed=0", "reason"]
    assert reason.startswith(f"{file}: not valid JSON (") and "line 1 column" in reason
    assert len(df[df["status"] == "complete"]) == 2 * 2 * EPISODES
    assert df[df["status"] == "unreadable"]["run"].isna().all()
    assert jobs(broken)["status"].tolist() == ["complete", "complete", "unreadable"]


@pytest.mark.parametrize("argv", [
    ["sweep"], ["sweep", "--csv"], ["navigation", "--table-only"],
    ["paired", "--pair", "alpha=0.05", "alpha=0.1"], ["suite"]])
def test_every_command_names_the_unreadable_job_under_its_table(broken, argv):
    status, out, _ = run(argv[0], broken, *argv[1:])
    assert status == 0
    file = broken / "alpha=0.2" / "seed=0" / "metrics.json"
    if "--csv" in argv:
        (line,) = [line for line in out.splitlines() if line.startswith("0.2,")]
        assert ",unreadable," in line and str(file) in line
        return
    assert len(table(out)) >= 1
    (line,) = [line for line in out.splitlines() if "unreadable" in line and line.startswith("-")]
    assert line.startswith(f"- {file.parent}: unreadable: {file}: not valid JSON (")


def test_compare_fig2_and_ablation_name_the_unreadable_jobs(broken, tmp_path):
    status, out, _ = run("compare", broken, broken)
    # alpha's two jobs hold the same runs: each sweep's agent has two, their mean
    assert status == 0 and table(out)[0][:3] == ["Dyna-MG(MixFS)", "2", "0.0000 [0.0000, 0.0000]"]
    assert sum(": unreadable: " in line for line in out.splitlines()) == 1  # named once
    acc = tmp_path / "acc"
    accuracy_job(acc / "model=mixfs" / "seed=0", [0.3, 0.3], ["model=mixfs"], PACKAGE_MIXFS)
    accuracy_job(acc / "model=mixfs_autograd" / "seed=0", [0.2, 0.2], ["model=mixfs_autograd"],
                 PACKAGE_MIXFS, "autograd")
    (acc / "model=mixfs3" / "seed=0").mkdir(parents=True)
    (acc / "model=mixfs3" / "seed=0" / "metrics.json").write_text('{"model": "mixfs3", "rms_r')
    status, out, _ = run("fig2", acc, "--table-only")
    assert status == 0 and [r[0] for r in table(out)] == ["MixFS", "MixFS (autograd)"]
    assert f"- {acc / 'model=mixfs3' / 'seed=0'}: unreadable: " in out


def test_arrays_that_do_not_fit_make_a_job_unreadable(tmp_path):
    root = tmp_path / "arrays"
    control_job(root / "0", [0.1, 0.2], ["+n=0"], dyna())
    wrong_kept = control_job(root / "1", [0.1, 0.2], ["+n=1"], dyna())
    no_returns = control_job(root / "2", [0.1, 0.2], ["+n=2"], dyna())
    for job, edit in ((wrong_kept, {"runs_kept": [0, 1, 2]}), (no_returns, {"returns": None})):
        metrics = json.loads((job / "metrics.json").read_text())
        metrics.update(edit)
        if edit.get("returns", 0) is None:
            del metrics["returns"]
        (job / "metrics.json").write_text(json.dumps(metrics))
    found = {j.id: j for j in data.read(root).jobs}
    assert [found[i].status for i in "012"] == ["complete", "unreadable", "unreadable"]
    assert found["1"].reason == (f"{wrong_kept / 'metrics.json'}: runs_kept names 3 runs but "
                                 "the job holds 2")
    assert found["2"].reason == (f"{no_returns / 'metrics.json'}: neither 'rms_runs' (an "
                                 "accuracy job) nor 'returns' (a control job) is in it")


def test_nothing_readable_is_one_line_and_status_2(tmp_path):
    root = tmp_path / "all_broken"
    for alpha in (0.1, 0.2):
        truncated(root / f"alpha={alpha}" / "seed=0", [f"alpha={alpha}"])
    status, out, err = run("sweep", root)
    assert (status, out) == (2, "")
    (line,) = err.splitlines()
    assert line.startswith("python -m mixfs_torch.analysis sweep: error: nothing here can be "
                           f"read: {root / 'alpha=0.1' / 'seed=0' / 'metrics.json'}: not valid")
    assert str(root / "alpha=0.2" / "seed=0" / "metrics.json") in line


def folders(tmp_path: Path) -> dict[str, Path]:
    """An empty folder, and a folder of files and subfolders none of which is a job's."""
    empty, other = tmp_path / "empty", tmp_path / "other"
    empty.mkdir()
    (other / "figures").mkdir(parents=True)
    (other / "notes.txt").write_text("not a job\n")
    (other / "figures" / "a.png").write_bytes(b"\x89PNG")
    return {"empty": empty, "other": other}


@pytest.mark.parametrize("which", ["empty", "other"])
@pytest.mark.parametrize("argv", [
    ["sweep", "{dir}"], ["navigation", "{dir}", "--table-only"], ["fig2", "{dir}", "--table-only"],
    ["paired", "{dir}", "--pair", "a=1", "a=2"], ["suite", "{dir}"], ["compare", "{dir}", "{dir}"],
    ["ablation", "{dir}", "{dir}", "--table-only"]])
def test_a_folder_without_jobs_is_one_line_and_status_2(tmp_path, which, argv):
    where = folders(tmp_path)[which]
    status, out, err = run(argv[0], *(a.format(dir=where) for a in argv[1:]))
    assert (status, out) == (2, "")
    (line,) = err.splitlines()
    assert f"{where}: no job or sweep in it: no metrics.json, .hydra/ or multirun.yaml" in line


@pytest.mark.parametrize("which", ["empty", "other"])
def test_load_of_a_folder_without_jobs_is_a_frame_without_rows(tmp_path, which):
    where = folders(tmp_path)[which]
    df = load(where)
    assert len(df) == 0
    assert list(df.columns[:8]) == ["job", "status", "seed", "run", "episode", "return",
                                    "length", "terminated"]
    assert {"label", "setting", "reason", "path", "sweep"} <= set(df.columns)
    assert len(jobs(where)) == 0


def test_a_single_jobs_folder_is_its_sweep_of_one(classes):
    job = classes / f"model._target_={CLIP}" / "seed=0"
    df = load(job)
    assert set(df["job"]) == {"seed=0"} and set(df["label"]) == {"Dyna-MG(ClipMixFS)"}
    assert set(df["setting"]) == {"Dyna-MG(ClipMixFS)"}  # no key varies in one job
    status, out, _ = run("sweep", job)
    assert status == 0
    assert table(out) == [["Dyna-MG(ClipMixFS)", "2", "0.7000 [0.6000, 0.8000]",
                           "0.7000 [0.6000, 0.8000]"]]
    status, out, _ = run("navigation", job, "--table-only")
    assert status == 0 and [r[0] for r in table(out)] == ["Dyna-MG(ClipMixFS)"]


# --- the columns -------------------------------------------------------------------------------

def test_the_columns_hold_no_copy_and_no_key_a_part_lacks(tmp_path):
    """``-m agent=dyna_simple,dyna_mixfs th2=0.3,0.4``: ``planner.th2`` is ``${th2}``,
    ``model.lr`` ``${alpha}``; Simple's model has no ``lambda_x``, ``update_rule`` or ``lr``
    (MixFS's are 0.0, two_step and 0.1 in both of its jobs). What varies: the agent, ``th2``,
    the model's target and ``constrain``."""
    root = tmp_path / "grid"
    models = {"dyna_simple": {"_target_": "mixfs_torch.models.SimpleDynamics", "alpha": 0.1,
                              "constrain": False},
              "dyna_mixfs": {"_target_": "mixfs_torch.models.MixFS", "alpha": 0.1,
                             "update_rule": "two_step", "lambda_x": 0.0, "lr": 0.1,
                             "constrain": True}}
    for name, agent in (("dyna_simple", SIMPLE), ("dyna_mixfs", dyna())):
        for th2 in (0.3, 0.4):
            job = control_job(root / f"agent={name},th2={th2}" / "seed=0", [th2, th2],
                              [f"agent={name}", f"th2={th2}"], agent, th2=th2, alpha=0.1)
            metrics = json.loads((job / "metrics.json").read_text())
            metrics["config"]["planner"] = {"_target_": "mixfs_torch.agent.DynaMG", "th2": th2,
                                            "alpha": 0.1}
            metrics["config"]["model"] = models[name]
            (job / "metrics.json").write_text(json.dumps(metrics))
    frame = jobs(root)
    values = list(frame.columns[2:frame.columns.get_loc("label")])
    assert values == ["agent", "th2", "model._target_", "model.constrain"]
    assert len(frame.columns) == len(set(frame.columns))
    # where lambda_x does vary among the jobs that have it, it is a column, empty for Simple
    job = root / "agent=dyna_mixfs,th2=0.4" / "seed=0"
    metrics = json.loads((job / "metrics.json").read_text())
    metrics["config"]["model"]["lambda_x"] = 1.0
    (job / "metrics.json").write_text(json.dumps(metrics))
    lambda_x = jobs(root).set_index("job")["model.lambda_x"]
    assert lambda_x["agent=dyna_mixfs,th2=0.3/seed=0"] == 0.0
    assert lambda_x["agent=dyna_mixfs,th2=0.4/seed=0"] == 1.0
    assert lambda_x[["agent=dyna_simple,th2=0.3/seed=0",
                     "agent=dyna_simple,th2=0.4/seed=0"]].isna().all()


def test_the_frame_speaks_the_jobs_words_for_their_statuses():
    """``metrics.json`` says ``complete`` (or ``stopped ...``), ``failed.jsonl`` ``failed``; the
    frame adds ``unreadable`` and its own words for jobs that wrote nothing."""
    assert data.STATUSES == ("complete", "stopped", "failed", "unreadable", "unfinished",
                             "not started")
    source = (helpers.ROOT / "mixfs_torch" / "experiments" / "control.py").read_text()
    assert 'self._metrics("complete")' in source
    assert '"status": "failed"' in (helpers.ROOT / "mixfs_torch" / "app.py").read_text()


def test_data_does_not_import_sweeps():
    """The reading of jobs (``data``) is below their grouping (``sweeps``): one way only."""
    tree = ast.parse((helpers.ROOT / "mixfs_torch" / "analysis" / "data.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            imported.add(node.module)
            imported.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            imported.update(a.name for a in node.names)
    assert not any(name.startswith("mixfs_torch.analysis") for name in imported), imported
    assert sweeps.data is data
