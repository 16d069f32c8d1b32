"""The commands the README, the docs and the configs' comments show run as written: each
``python -m mixfs_torch.<app> ...`` line passes the app's command-line check, composes, and every
value is allowed, down to the task and the features that a job builds first (``max_units``:
8^4 units for CartPole or 8^6 for Acrobot would be refused there), for every job of a sweep the
line itself writes out (``alpha=0.05,0.1``; a preset's own sweep is run by
``test_presets.py``). Nothing is run: a job with one run is built and left. A line the pages
show being refused is given to the app's own ``--check``, which must refuse it (status 2, the key
named). Every analysis command shown (``python -m mixfs_torch.analysis VERB ...``, or a verb's
module) is parsed by the entry point, and run, exit status 0, on the sweeps the pages' own
commands make (``hydra.sweep.dir=outputs/multirun/NAME``) run tiny, each figure it names
written."""

from __future__ import annotations

import itertools
import re
import shlex
import shutil
from pathlib import Path

import helpers
import pytest
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import open_dict

from mixfs_torch import options
from mixfs_torch.analysis import cli as analysis
from mixfs_torch.analysis import jobs as job_frame
from mixfs_torch.analysis import style
from mixfs_torch.config import validate
from mixfs_torch.experiments import control
from mixfs_torch.refusals import refusals

APPS = ("navigate", "control", "accuracy")
PAGES = [helpers.ROOT / "README.md", *sorted((helpers.ROOT / "docs").glob("*.md"))]
CONFIGS = sorted((helpers.ROOT / "conf").rglob("*.yaml"))


def shown(path) -> list[str]:
    """The ``python -m mixfs_torch.`` command lines of a page's code blocks (a ``$`` prompt
    dropped) or of a config's comments (a ``#`` dropped), a line continued with ``\\`` joined;
    a sentence that starts like one (``python -m mixfs_torch.navigate is ...``) is none."""
    text = path.read_text()
    if path.suffix == ".md":
        lines = "\n".join(re.findall(r"```[a-z]*\n(.*?)```", text, re.S)).splitlines()
        lines = [line.strip().removeprefix("$ ") for line in lines]
    else:
        lines = [line.lstrip("#").strip() for line in text.splitlines() if line.startswith("#")]
    joined = "\n".join(lines).replace("\\\n", " ").splitlines()
    return [line for line in joined if line.startswith("python -m mixfs_torch.") and
            is_command(line)]


def is_command(line: str) -> bool:
    try:
        words = shlex.split(line, comments=True)
    except ValueError:  # an apostrophe of a sentence
        return False
    app = words[2].removeprefix("mixfs_torch.") in APPS
    return not app or all("=" in w or w.startswith("-") for w in words[3:])


#: what the pages show being refused (the app stops with status 2, naming the key): a value, or
#: one value of a sweep (the whole sweep is refused before its first job)
REFUSED = {"th1=5", "alpah=0.05", "env=line1d", "planner.th2=0.9", "runs=abc",
           "th2=0.1,0.2,1.5,0.3"}
#: a user's own module, which the pages name as a placeholder: its command line is checked
USERS_OWN = ("my_module",)

#: each line once, where it is shown first (the README and the docs repeat some)
COMMANDS = list({line: (f"{path.relative_to(helpers.ROOT)}: {line}", line)
                 for path in reversed([*PAGES, *CONFIGS]) for line in shown(path)}.values())


@pytest.mark.quick
def test_the_pages_show_the_suites_commands():
    lines = [line for _, line in COMMANDS]
    assert any("env.id=Acrobot-v1" in line for line in lines)
    assert any("env.id=CartPole-v1" in line for line in lines)
    assert any("experiment=classic_control" in line for line in lines)
    assert len(lines) > 50


def jobs(app: str, overrides: list[str]) -> list[list[str]]:
    """The overrides of each job that a command line makes: its own sweeps (``a=1,2 b=3,4``)
    and those of the preset it names (``hydra.sweeper.params``), its own winning a key both
    sweep, as in Hydra's sweeper."""
    given = OverridesParser.create().parse_overrides(overrides)
    # a preset's sweep is its group's: composed of the line's group choices alone (a value,
    # th2=0.1, sets no hydra.sweeper.params), once for the lines that make the same choices
    groups = options.groups(app)
    chosen = [o.input_line for o in given
              if not o.is_sweep_override() and o.key_or_group in groups]
    swept = dict(helpers.compose(app, *chosen, hydra=True).hydra.sweeper.params or {})
    keys = {o.key_or_group for o in given}
    preset = [f"{k}={v}" for k, v in swept.items() if k not in keys]
    choices = []
    for o in [*given, *OverridesParser.create().parse_overrides(preset)]:
        if o.is_discrete_sweep():
            prefix = "+" if o.is_add() else ""
            choices.append([f"{prefix}{o.key_or_group}={v}" for v in o.sweep_string_iterator()])
        else:
            choices.append([o.input_line])
    return [list(job) for job in itertools.product(*choices)]


#: the jobs checked so far, by their overrides
CHECKED: set[tuple[str, ...]] = set()
# one worker for them all under xdist, so that a job two lines share is checked once
pytestmark = pytest.mark.xdist_group("doc-commands")


def composed(app: str, overrides: list[str]):
    """The config a job of the app gets: Hydra's own config set aside, where its resolver finds
    it (``${hydra:runtime.choices.env}``), as in a job."""
    cfg = helpers.compose(app, *overrides, hydra=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


@pytest.mark.parametrize("where, line", COMMANDS, ids=[w for w, _ in COMMANDS])
def test_a_shown_command_runs_as_written(where, line):
    words = shlex.split(line, comments=True)
    module = words[2]
    app = module.removeprefix("mixfs_torch.")
    if app not in APPS:
        return  # an analysis command: test_a_shown_analysis_command_runs_on_its_sweep
    overrides = [w for w in words[3:] if w not in ("-m", "--multirun", "--check")]
    assert not [w for w in overrides if w.startswith("-")], "an option this test does not know"
    if not torch.cuda.is_available():  # a GPU's command, checked as if on the CPU here
        overrides = [re.sub(r"^device=cuda(:\d+)?$", "device=cpu", w) for w in overrides]
    if set(overrides) & REFUSED:  # the app's own check (--check), which runs nothing
        done = helpers.run_main(app, "--check", *words[3:], cwd=helpers.ROOT)
        keys = {w.split("=")[0] for w in set(overrides) & REFUSED}
        assert done.returncode == 2 and all(k in done.stderr for k in keys), done.stderr[-2000:]
        assert "Traceback" not in done.stderr and not done.stdout
        return
    assert refusals(app, overrides) == []
    if any(own in line for own in USERS_OWN):
        return
    multirun = "-m" in words or "--multirun" in words
    own = [o for o in overrides if not o.startswith(("hydra.", "hydra/"))]
    for job in jobs(app, own) if multirun else [own]:
        if (app, *sorted(job)) in CHECKED:
            continue  # the same job as another line's (another folder, the same preset)
        CHECKED.add((app, *sorted(job)))
        cfg = composed(app, job)
        validate(cfg)
        if app != "accuracy":
            with open_dict(cfg):
                cfg.runs = 1
            control.build(cfg, helpers.CPU, helpers.F64)


# --- the analysis commands ---------------------------------------------------------------------

SWEEP_DIR = re.compile(r"^outputs/multirun/(\w+)$")


def made_sweeps() -> dict[str, tuple[str, list[str]]]:
    """The sweeps the pages' commands make, by name (``hydra.sweep.dir=outputs/multirun/NAME``):
    the app and its overrides, of the line that shows it first."""
    found = {}
    for _, line in reversed(COMMANDS):
        words = shlex.split(line, comments=True)
        named = [m[1] for w in words if w.startswith("hydra.sweep.dir=")
                 and (m := SWEEP_DIR.match(w.removeprefix("hydra.sweep.dir=")))]
        if words[2].removeprefix("mixfs_torch.") in APPS and named:
            found[named[0]] = (words[2].removeprefix("mixfs_torch."),
                               [w for w in words[3:] if w not in ("-m", "--multirun")])
    return found


SWEEPS = made_sweeps()
#: a placeholder the pages write for one job's folder: the shown sweep of such a job, and what
#: the job is (values of its row in ``mixfs_torch.analysis.jobs``)
JOBS = {"JOB_DIR": ("fig4", {"agent.model": "mixfs"}),
        "CARTPOLE_JOB": ("classic_control", {"agent.model": "mixfs", "task.id": "CartPole-v1"})}
MODULE_VERBS = {module: verb for verb, module in analysis.VERBS.items()}
ANALYSIS = [(where, line) for where, line in COMMANDS
            if line.split()[2].startswith("mixfs_torch.analysis")]


def analysis_argv(line: str) -> list[str]:
    """The entry point's arguments of a shown analysis line: ``VERB ...`` (a verb's module
    names its verb), a shell redirection (``> alpha.csv``) left out."""
    words = shlex.split(line, comments=True)
    if ">" in words:
        words = words[:words.index(">")]
    module = words[2]
    if module == "mixfs_torch.analysis":
        return words[3:]
    return [MODULE_VERBS[module.removeprefix("mixfs_torch.analysis.")], *words[3:]]


@pytest.mark.quick
def test_the_pages_show_every_verb_and_every_sweep_it_reads():
    assert {analysis_argv(line)[0] for _, line in ANALYSIS} == set(analysis.VERBS)
    read = {m[1] for _, line in ANALYSIS for w in shlex.split(line, comments=True)
            if (m := SWEEP_DIR.match(w))}
    assert read <= set(SWEEPS), f"read but never made by a shown command: {read - set(SWEEPS)}"


@pytest.mark.quick
@pytest.mark.parametrize("where, line", ANALYSIS, ids=[w for w, _ in ANALYSIS])
def test_a_shown_analysis_command_is_parsed_by_the_entry_point(where, line):
    argv = analysis_argv(line)
    args = analysis.parser().parse_args(argv)  # a verb or an option it does not know: exit 2
    assert args.verb_run.__module__ == f"mixfs_torch.analysis.{analysis.VERBS[argv[0]]}"


def job_folder(tiny_sweep, placeholder: str, into: Path) -> Path:
    """A copy, in ``into``, of the job a placeholder stands for (``JOBS``)."""
    name, values = JOBS[placeholder]
    app, overrides = SWEEPS[name]
    rows = job_frame(tiny_sweep(app, *overrides))
    for key, value in values.items():
        rows = rows[rows[key] == value]
    assert len(rows), f"no job of {name} is {values}"
    return Path(shutil.copytree(rows["path"].iloc[0], into / placeholder))


@pytest.mark.parametrize("where, line", ANALYSIS, ids=[w for w, _ in ANALYSIS])
def test_a_shown_analysis_command_runs_on_its_sweep(where, line, tiny_sweep, tmp_path,
                                                    monkeypatch, capsys):
    argv, written = [], []
    for word in analysis_argv(line):
        if (m := SWEEP_DIR.match(word)):
            app, overrides = SWEEPS[m[1]]
            word = str(tiny_sweep(app, *overrides))
        elif word in JOBS:
            word = str(job_folder(tiny_sweep, word, tmp_path))
        elif word.endswith(".png"):
            word = str(tmp_path / Path(word).name)
            written.append(Path(word))
        argv.append(word)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(style, "DPI", 30)  # every figure drawn whole, in fewer pixels
    assert analysis.main(argv) == 0
    out, err = capsys.readouterr()
    assert out and "Traceback" not in err
    assert [p for p in written if not p.is_file()] == []
