"""Deliberate bugs, one at a time, against the quick tests: which of them does no test catch?

    python tools/mutants.py --list                  # the mutants, and whether each still applies
    python tools/mutants.py                         # every mutant (about 40 minutes on 2 cores)
    python tools/mutants.py --only c-plan-th2-ge    # some of them (NAME, or a prefix: c-plan)
    python tools/mutants.py -j 2 --markdown         # two at a time; the table in Markdown

Each mutant is one exact-text replacement in one file of the package. For each, the tool makes
a scratch copy of the checkout (its tracked and untracked-but-not-ignored files: no .venv, no
outputs), applies the replacement there, and runs the quick tests in it (``pytest -x -m "not
slow"``, stopping at the first failure) with ``PYTHONPATH`` at the copy and a kernel cache of
the tool's own (``MIXFS_TORCH_CACHE``), so the compiled kernels of a mutated ``step.h`` are
built for it alone. A mutant is

- ``caught`` by the first test that failed (a test that also fails without the mutant does not
  count: the tool runs it on the unmutated copy, and where it fails there too, runs the mutant
  again without it);
- ``SURVIVED`` where every quick test passed;
- ``stale`` where its text no longer matches exactly once (the code moved on: update the list);
- ``timeout`` or ``error`` where pytest did not finish or could not run.

A mutant of a twinned torch method (``mixfs_torch.kernels.twins``) changes that method's
fingerprint, which would send its part to torch and fail the fingerprint test at once, a catch
that says nothing about the method's behaviour. The copy's fingerprints are therefore
regenerated after the replacement (``python -m mixfs_torch.kernels.twins``), as whoever edits a
twinned method does; ``--keep-fingerprints`` leaves them stale.

The tests a mutant's bug most likely breaks run first (``first``: an order, not a selection;
every quick test still runs until one fails). The tool is not part of the test suite, nor of CI.
Exit status: 0 where every mutant run was caught, 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIRST_ENV = "MIXFS_MUTANT_FIRST"  # the order of the tests, for this module as a pytest plugin


@dataclass(frozen=True)
class Mutant:
    """``old`` replaced by ``new`` in ``path`` (and each ``(old, new)`` of ``more`` after it,
    where a bug moves code): a deliberate bug, said in ``what``. Each ``old`` must be found
    exactly once. ``first``: the tests to run first."""

    name: str
    path: str
    old: str
    new: str
    what: str
    first: tuple[str, ...] = ()
    more: tuple[tuple[str, str], ...] = ()

    @property
    def edits(self) -> tuple[tuple[str, str], ...]:
        return ((self.old, self.new), *self.more)


STEP, KC = "mixfs_torch/kernels/step.h", "mixfs_torch/kernels/kernels.c"
DYNA_MG, Q, AGENT = "mixfs_torch/agent/dyna_mg.py", "mixfs_torch/agent/q.py", \
    "mixfs_torch/agent/agent.py"
SIMPLE, MIXFS, REWARD, BASE = ("mixfs_torch/models/simple.py", "mixfs_torch/models/mixfs.py",
                               "mixfs_torch/models/reward.py", "mixfs_torch/models/base.py")
CONTROL = "mixfs_torch/experiments/control.py"

# the code the learn-order mutants move
_PLAN = """            self.planner.plan(self.q.theta, self.model.transition_matrix, self.reward.b,
                              tr.active)"""
_C_PUT = "    NAME(put_features)(R, K, queue, phi, delta, active, th1);"
_C_REWARD = "    NAME(reward_update)(R, A, K, b, phi, action, reward, active, r_alpha);"
_C_SKIP = """        if (!plan)
            continue;"""
_C_PLAN = """        if (active[r])
            NAME(plan_run)(A, K, theta + RA * K, 0, matrix_t + matrices, b + RA * K,
                           queue + r * K, updates + r, 0, n_plan, (REAL)th2, (REAL)p_gamma,
                           (REAL)p_alpha, &m);"""
_C_LOOP_END = _C_PLAN + "\n    }"
_C_MODEL = """        if (kind == 0)
            NAME(simple_update)(1, A, K, F + matrices, constrain ? 0 : matrix_t + matrices,
                                phi + r * K, action + r, phi_next + r * K, active + r, m_alpha,
                                stale + RA, feature_sq + r, 1);
        else
            NAME(mixfs_update)(1, A, K, D, F + matrices, W + RA * D * K, d + RA * D,
                               Am ? Am + RA * D * D : 0, a_rate, coef + r * M * K, x + r * D,
                               phi + r * K, action + r, x_next + r * D, phi_next + r * K,
                               active + r, m_alpha, stale + RA, feature_sq + r, state + r,
                               floor_, exp_floor, 1);
        sum_feature_sq[r] += feature_sq[r];
        sum_feature_steps[r] += active[r];
        job_feature_sq[r] += feature_sq[r];
        job_steps[r] += active[r];
        if (kind == 1)
            job_state[r] += state[r];"""
# the torch learn's model update and its errors' sums
_MODEL = """            errors = self.model.update(tr)
            # add_, not +=: a module's += sets the attribute again, through nn.Module's slow path
            self._feature_sq.add_(errors.feature_sq)
            self._feature_steps.add_(tr.active)
            self._job_feature_sq.add_(errors.feature_sq)
            self._job_steps.add_(tr.active)
            if errors.state is not None:
                self._job_state.add_(errors.state)"""
_PUT = "            self.planner.put_features(tr.phi, delta, tr.active)"

PLANNER_TESTS = ("tests/test_planner_oracle.py", "tests/test_agent.py",
                 "tests/test_planner_orders.py", "tests/test_learn_by_hand.py")
MODEL_TESTS = ("tests/test_models.py", "tests/test_learn_by_hand.py", "tests/test_kernels.py")
LEARN_TESTS = ("tests/test_learn_by_hand.py", "tests/test_agent.py", "tests/test_kernels.py")


def _c_after_plan(name: str, text: str, what: str) -> Mutant:
    """The fused learn with ``text`` (a call for every run, before the runs' loop) moved after
    the loop, and so after the pops."""
    return Mutant(name, STEP, text + "\n", "", what, LEARN_TESTS,
                  more=((_C_LOOP_END, _C_LOOP_END + "\n" + text),))


def _c_model_after_plan(what: str) -> Mutant:
    """The fused learn with a run's model update moved after its pops: where nothing is
    queued, to just before the loop goes on to the next run, else after the plan."""
    inside = "\n".join("    " + line if line else line for line in _C_MODEL.splitlines())
    return Mutant("c-learn-model-after-plan", STEP, _C_MODEL + "\n", "", what, LEARN_TESTS,
                  more=((_C_SKIP, "        if (!plan) {\n" + inside + "\n            continue;"
                         "\n        }"), (_C_PLAN, _C_PLAN + "\n" + _C_MODEL)))


#: the seven bugs a reviewer put in by hand first
REVIEWED = [
    Mutant("torch-mixfs-dF-post-update", MIXFS,
           '''            phi_pred = matvec(p["dF"], tr.phi) + self.features(x_pred)  # line 2
            residual, state_residual = tr.phi_next - phi_pred, tr.x_next - x_pred
            state_error = state_residual * step
            feature_error = residual * step
            for name, increment in self._state_steps(state_error, tr).items():  # lines 3-4
                flat[name].index_add_(0, pairs, increment)
''',
           '''            state_residual = tr.x_next - x_pred
            state_error = state_residual * step
            for name, increment in self._state_steps(state_error, tr).items():  # lines 3-4
                flat[name].index_add_(0, pairs, increment)
            p = {n: t.index_select(0, pairs) for n, t in flat.items()}
            phi_pred = matvec(p["dF"], tr.phi) + self.features(self._next_state(tr.x, tr.phi, p))
            residual = tr.phi_next - phi_pred
            feature_error = residual * step
''',
           "Alg. 2 on torch: dF learns from the prediction after W and d's update", MODEL_TESTS),
    Mutant("c-mixfs-dF-post-update", STEP,
           "            NAME(step_rows)(dFa + j0 * K, error, p, K, n);\n", "",
           "Alg. 2 compiled: dF learns from the prediction after W and d's update", MODEL_TESTS,
           more=(("""        stale[pair] = 1;
        feature_sq[r] = sq;
        state[r]""", """        NAME(next_state)(xr, p, Wa, da, Aa, D, K, -1, x_pred);
        NAME(features_one)(coef + r * M * K, used, U, D, K, x_pred, phi_pred, (REAL)floor_,
                           (REAL)exp_floor);
        for (i64 j = 0; j < K; j++) {
            REAL *row = dFa + j * K;
            const REAL error = (target[j] - (NAME(dot)(row, p, K) + phi_pred[j])) * (REAL)alpha;
            for (i64 k = 0; k < K; k++)
                row[k] += error * p[k];
        }
        stale[pair] = 1;
        feature_sq[r] = sq;
        state[r]"""),)),
    Mutant("c-refresh-d-factor", STEP,
           "        out[e] = v + da[e];",
           "        out[e] = v + (W_col >= 0 ? (REAL)1.0001 : (REAL)1) * da[e];",
           "the compiled refresh's points take 1.0001 d_a", MODEL_TESTS),
    Mutant("torch-plan-drop-j-ne-i", DYNA_MG,
           "            pred.scatter_(1, i1, False)\n", "",
           "the torch planner: i is its own predecessor (eq. 6's j != i dropped)", PLANNER_TESTS),
    Mutant("torch-plan-th2-ge", DYNA_MG,
           "pred = (F_i > self.th2) & live.unsqueeze(1)",
           "pred = (F_i >= self.th2) & live.unsqueeze(1)",
           "the torch planner: F_i >= th2 (eq. 7)", PLANNER_TESTS),
    Mutant("c-plan-th2-ge", STEP,
           "if (j == i || !(F_i[j] > th2))", "if (j == i || !(F_i[j] >= th2))",
           "the compiled planner: F_i[j] >= th2 (eq. 7)", PLANNER_TESTS),
    Mutant("c-put-th1-ge", STEP,
           "if (p[i] > (REAL)th1 && !(priority <= q[i]))",
           "if (p[i] >= (REAL)th1 && !(priority <= q[i]))",
           "the compiled put_features: phi[i] >= th1 (Alg. 1 line 16)", PLANNER_TESTS),
]

#: a boundary flip of every comparison of the kernels' planner, queue and episode records and
#: of agent/'s planners, but those whose flip changes nothing (docs/testing.md says which)
BOUNDARIES = [
    Mutant("c-plan-queue-tie", STEP, "if (q[k] > q[i])", "if (q[k] >= q[i])",
           "the compiled pop: of equal priorities the last index", PLANNER_TESTS),
    Mutant("c-plan-empty-ge", STEP, "if (!(q[i] > 0))", "if (!(q[i] >= 0))",
           "the compiled pop: an empty queue pops feature 0", PLANNER_TESTS),
    Mutant("c-plan-argmax-tie", STEP, "if (a == 0 || row[j] > F_i[j]) {",
           "if (a == 0 || row[j] >= F_i[j]) {",
           "the compiled argmax_a: of equal F_a[i, j] the last action", PLANNER_TESTS),
    Mutant("c-plan-drop-j-ne-i", STEP, "if (j == i || !(F_i[j] > th2))",
           "if (!(F_i[j] > th2))",
           "the compiled planner: i is its own predecessor (eq. 6's j != i dropped)",
           PLANNER_TESTS),
    Mutant("c-lazy-bound-margin", STEP,
           "        if (out[j] <= th2)          /* at most th2",
           "        if (out[j] <= th2 + (REAL)0.02) /* at most th2",
           "the fused learn's rows: an entry up to 0.02 above th2 taken for one at most th2",
           ("tests/test_lazy_rows.py", *PLANNER_TESTS)),
    Mutant("c-lazy-bound-below", STEP,
           "REAL bound = dF_i[j] + (REAL)exp_below_zero((double)z) * (1 + slack) + slack;",
           "REAL bound = dF_i[j] + (REAL)exp_below_zero((double)z) * (1 - slack) - slack;",
           "the fused learn's rows: the bound's margin taken off instead of added",
           ("tests/test_lazy_rows.py", *PLANNER_TESTS)),
    Mutant("c-plan-n-plan-le", STEP, "for (i64 pop = 0; pop < n_plan; pop++)",
           "for (i64 pop = 0; pop <= n_plan; pop++)",
           "the compiled planner: n_plan + 1 pops", PLANNER_TESTS),
    Mutant("c-any-queued-ge", STEP, "if (queue[r * K + i] > 0)", "if (queue[r * K + i] >= 0)",
           "any_queued: true for an empty queue (the matrices refreshed for nothing)",
           ("tests/test_agent.py", "tests/test_learn_by_hand.py")),
    Mutant("c-record-active-le", STEP, "active[r] = episode[r] < E && !dropped[r];",
           "active[r] = episode[r] <= E && !dropped[r];",
           "the compiled episode records: a run goes on after its last episode",
           ("tests/test_learn_by_hand.py", "tests/test_kernels.py")),
    Mutant("c-act-cdf-lt", STEP, "below += cumulative <= u[r];", "below += cumulative < u[r];",
           "the compiled policy: a uniform equal to a cumulative probability stays below it",
           ("tests/test_agent.py",)),
    Mutant("torch-put-th1-ge", DYNA_MG, "keep = (phi > self.th1) & active.unsqueeze(-1)",
           "keep = (phi >= self.th1) & active.unsqueeze(-1)",
           "the torch put_features: phi[i] >= th1", PLANNER_TESTS),
    Mutant("torch-plan-live-ge", DYNA_MG, "live = (priority > 0) & active",
           "live = (priority >= 0) & active",
           "the torch pop: an empty queue pops feature 0", PLANNER_TESTS),
    Mutant("torch-plan-n-plan-plus-one", DYNA_MG,
           """        rows = None
        for _ in range(self.n_plan):""",
           """        rows = None
        for _ in range(self.n_plan + 1):""",
           "the torch planner: n_plan + 1 pops", PLANNER_TESTS),
    Mutant("torch-act-cdf-lt", Q, "below = probs.cumsum(-1) <= u.unsqueeze(-1)",
           "below = probs.cumsum(-1) < u.unsqueeze(-1)",
           "the torch policy: a uniform equal to a cumulative probability stays below it",
           ("tests/test_agent.py",)),
]

#: dropped terms and swapped orders: the planners' sweeps, the models and the learn, both paths
TERMS = [
    Mutant("torch-seq-no-coupling", DYNA_MG,
           "                q.scatter_add_(2, a_m[n], delta.view(r, 1, 1) * coupling_m[n])\n",
           "                pass\n",
           "the torch sequential sweep: later predecessors do not see earlier updates",
           PLANNER_TESTS),
    Mutant("torch-reference-drop-gamma", DYNA_MG,
           "delta = b[runs, a, j] + self.gamma * q_next - theta_a_j",
           "delta = b[runs, a, j] - theta_a_j",
           "the reference sweep: no max_a' theta_a' . F_a e_j in line 22", PLANNER_TESTS),
    Mutant("c-backup-drop-gamma", STEP, "REAL delta = br[a * K + j] + gamma * next - now;",
           "REAL delta = br[a * K + j] - now;",
           "the compiled backup: no max_a' theta_a' . F_a e_j in line 22", PLANNER_TESTS),
    Mutant("torch-q-drop-bootstrap", Q, "delta = (reward + self.gamma * q_next - q_now) * active",
           "delta = (reward - q_now) * active", "torch Q(0): no gamma max_a theta_a . phi'",
           ("tests/test_agent.py", "tests/test_learn_by_hand.py")),
    Mutant("c-q-drop-bootstrap", STEP,
           "REAL dr = reward[r] + (REAL)gamma * next - NAME(dot)(row, p, K);",
           "REAL dr = reward[r] - NAME(dot)(row, p, K);",
           "compiled Q(0): no gamma max_a theta_a . phi'",
           ("tests/test_agent.py", "tests/test_learn_by_hand.py")),
    Mutant("torch-reward-drop-prediction", REWARD,
           "error = ((tr.reward - (b.index_select(0, pairs) * tr.phi).sum(-1))",
           "error = ((tr.reward + 0 * (b.index_select(0, pairs) * tr.phi).sum(-1))",
           "the torch reward model: no - b_a . phi", MODEL_TESTS),
    Mutant("c-reward-drop-prediction", STEP,
           "REAL error = (reward[r] - NAME(dot)(row, p, K)) * (REAL)alpha;",
           "REAL error = (reward[r]) * (REAL)alpha;",
           "the compiled reward model: no - b_a . phi", MODEL_TESTS),
    Mutant("torch-simple-drop-prediction", SIMPLE,
           "residual = tr.phi_next - matvec(F.index_select(0, pairs), tr.phi)",
           "residual = tr.phi_next + 0 * matvec(F.index_select(0, pairs), tr.phi)",
           "torch Simple: no - F_a phi (Alg. 1 line 13)", MODEL_TESTS),
    Mutant("c-simple-drop-prediction", STEP,
           "REAL residual = target[j] - fit[t];",
           "REAL residual = target[j];", "compiled Simple: no - F_a phi", MODEL_TESTS),
    Mutant("torch-simple-transpose-not-stepped", SIMPLE,
           '''            self._matrix_t.view(-1, k, k).index_add_(
                0, pairs, tr.phi.unsqueeze(-1) * error.unsqueeze(-2))''',
           '''            pass''',
           "torch Simple, unconstrained: F^T does not follow F's update", MODEL_TESTS),
    Mutant("c-simple-transpose-not-stepped", STEP,
           """        if (Ft)
            NAME(add_outer)(Ft + pair * K * K, p, error, K);
""", "",
           "compiled Simple, unconstrained: F^T does not follow F's update", MODEL_TESTS),
    Mutant("torch-mixfs-drop-d", MIXFS, 'return x + matvec(p["W"], phi) + p["d"]',
           'return x + matvec(p["W"], phi)', "torch MixFS: no d_a in eq. 11", MODEL_TESTS),
    Mutant("c-mixfs-drop-d", STEP, "        out[e] = v + da[e];", "        out[e] = v;",
           "compiled MixFS: no d_a in eq. 11", MODEL_TESTS),
    Mutant("torch-mixfs-drop-W-step", MIXFS,
           'return {"W": error.unsqueeze(-1) * tr.phi.unsqueeze(-2), "d": error}',
           'return {"W": 0 * error.unsqueeze(-1) * tr.phi.unsqueeze(-2), "d": error}',
           "torch Alg. 2: no line 3 (W)", MODEL_TESTS),
    Mutant("c-mixfs-drop-W-step", STEP, "                row[k] += state_error[e] * p[k];",
           "                row[k] += 0 * p[k];", "compiled Alg. 2: no line 3 (W)",
           MODEL_TESTS),
    Mutant("torch-mixfs-drop-dF-prediction", MIXFS,
           '''            phi_pred = matvec(p["dF"], tr.phi) + self.features(x_pred)  # line 2''',
           '''            phi_pred = self.features(x_pred)  # line 2''',
           "torch Alg. 2: line 2 without dF_a phi", MODEL_TESTS),
    Mutant("c-mixfs-drop-dF-prediction", STEP,
           "REAL residual = target[j] - (fit[t] + phi_pred[j]);",
           "REAL residual = target[j] - phi_pred[j];",
           "compiled Alg. 2: line 2 without dF_a phi", MODEL_TESTS),
    Mutant("torch-mixfs-points-drop-W", MIXFS,
           'return mu + p["W"].transpose(-1, -2) + p["d"].unsqueeze(-2)',
           'return mu + p["d"].unsqueeze(-2)',
           "torch MixFS's transition matrix: points mu_i + d_a, no W_a[:, i] (eq. 9)",
           MODEL_TESTS),
    Mutant("c-refresh-drop-dF", STEP, "rows[b * K + j] = dF_j[at[b]] + rows[b * K + j] * scale[b];",
           "rows[b * K + j] = rows[b * K + j] * scale[b];",
           "the compiled refresh: F_a without dF_a (eq. 9)", MODEL_TESTS),
    Mutant("torch-constrain-no-normalise", BASE, "    return F.div_(total)", "    return F",
           "torch section 3.3.2: a column summing above 1 is not normalised", MODEL_TESTS),
    Mutant("c-constrain-no-normalise", STEP, "    if (total > 1) {", "    if (0) {",
           "compiled section 3.3.2: a column summing above 1 is not normalised", MODEL_TESTS),
    Mutant("c-mixfs3-drop-A", STEP, "            v = v + NAME(dot)(Aa + e * D, x, D);",
           "            v = v + 0 * NAME(dot)(Aa + e * D, x, D);",
           "compiled MixFS3: no A_a x in the state part",
           ("tests/test_beyond_paper.py", "tests/test_kernels.py")),
    Mutant("torch-learn-model-after-plan", AGENT, _MODEL + "\n", "",
           "torch learn: the model learns after the pops (they plan on the old matrices)",
           LEARN_TESTS, more=((_PLAN, _PLAN + "\n" + _MODEL),)),
    Mutant("torch-learn-put-after-plan", AGENT, _PUT + "\n", "",
           "torch learn: the step's features queued after the pops (Alg. 1 lines 15-17, 18-24)",
           LEARN_TESTS, more=((_PLAN, _PLAN + "\n" + _PUT),)),
    _c_after_plan("c-learn-put-after-plan", _C_PUT,
                  "the fused learn: the step's features queued after the pops"),
    _c_after_plan("c-learn-reward-after-plan", _C_REWARD,
                  "the fused learn: the reward model learns after the pops (they plan on the "
                  "old b)"),
    _c_model_after_plan("the fused learn: the model learns after the pops (they plan on the "
                        "old matrices)"),
    Mutant("c-record-drop-length", STEP, "        episode_length[r] += active[r];\n", "",
           "the compiled episode records: lengths not counted",
           ("tests/test_learn_by_hand.py", "tests/test_kernels.py")),
]

#: every mutant; removing one is removing its line (the episode records' go with their twin)
MUTANTS: list[Mutant] = [*REVIEWED, *BOUNDARIES, *TERMS]


# --- the scratch copy ----------------------------------------------------------------------

#: left out of the copy where the checkout is no git repository (else git's ignore rules say)
_NOT_COPIED = {".git", ".venv", "outputs", "__pycache__", ".pytest_cache", ".ruff_cache",
               "build", "dist", "multirun", "runs"}


def checkout_files(root: Path) -> list[str]:
    """The checkout's tracked files and its untracked ones that git does not ignore (without
    git: every file outside ``_NOT_COPIED``)."""
    try:
        done = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                               "--exclude-standard"], cwd=root, capture_output=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()
                      and not _NOT_COPIED & set(p.relative_to(root).parts)
                      and not p.name.endswith(".egg-info"))
    return sorted({f for f in done.stdout.decode().split("\0") if f and (root / f).is_file()})


def make_copy(root: Path, into: Path) -> None:
    for name in checkout_files(root):
        target = into / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / name, target)


def apply(copy: Path, mutant: Mutant) -> str | None:
    """The mutant applied in ``copy``; the reason it cannot be, or None."""
    path = copy / mutant.path
    if not path.is_file():
        return f"stale: {mutant.path} is gone"
    text = path.read_text()
    for n, (old, new) in enumerate(mutant.edits):
        count = text.count(old)
        if count != 1:
            return f"stale: its text {n + 1} is found {count} times in {mutant.path}, not once"
        text = text.replace(old, new)
    path.write_text(text)
    return None


_FINGERPRINTS = re.compile(r"^FINGERPRINTS: dict\[str, dict\[str, str\]\] = \{\n.*?^\}\n",
                           re.S | re.M)


def refingerprint(copy: Path, env: dict[str, str]) -> None:
    """The copy's ``twins.FINGERPRINTS`` made those of its code (a mutated torch method's)."""
    done = subprocess.run([sys.executable, "-m", "mixfs_torch.kernels.twins"], cwd=copy,
                          env=env, capture_output=True, text=True)
    if done.returncode != 0:
        last = " ".join(done.stderr.strip().splitlines()[-2:])
        raise RuntimeError(f"the fingerprints could not be printed: {last[-300:]}")
    printed = re.sub(r"  # changed: registered \S+", "", done.stdout)
    block = _FINGERPRINTS.search(printed)
    twins = copy / "mixfs_torch" / "kernels" / "twins.py"
    text = twins.read_text()
    if block is None or _FINGERPRINTS.search(text) is None:
        raise RuntimeError("the FINGERPRINTS block was not found")
    twins.write_text(_FINGERPRINTS.sub(lambda _: block.group(0), text, count=1))


# --- a run ----------------------------------------------------------------------------------

@dataclass
class Result:
    mutant: Mutant
    outcome: str  # caught, SURVIVED, stale, timeout, error
    by: str = ""  # the test that caught it, or why it is stale or in error
    seconds: float = 0.0


#: fails where the copy's compiled kernels do not build
_BUILDS = ("import logging, torch; logging.basicConfig(); from mixfs_torch import kernels; "
           "assert kernels.load(torch.float64) is not None, 'no kernels'")
_FAILED = re.compile(r"^(?:FAILED|ERROR) (\S+)", re.M)


def quick_tests(deselect: list[str], extra: list[str]) -> list[str]:
    """The quick tests, stopping at the first failure, in the order this plugin gives them."""
    args = [sys.executable, "-m", "pytest", "-x", "-q", "-m", "not slow", "-p",
            "no:cacheprovider", "-p", "mutants", *extra]
    for test in deselect:
        args += ["--deselect", test]
    return [*args, "tests"]


def run_tests(copy: Path, env: dict[str, str], args: list[str], first: tuple[str, ...],
               timeout: float) -> tuple[int | None, str]:
    env = {**env, FIRST_ENV: ",".join(first)}
    try:
        done = subprocess.run(args, cwd=copy, env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, ""
    return done.returncode, done.stdout + done.stderr


def first_failure(output: str) -> str | None:
    found = _FAILED.search(output)
    return found.group(1) if found else None


def try_mutant(mutant: Mutant, copy: Path, env: dict[str, str], args: argparse.Namespace,
               known_bad: set[str], lock: threading.Lock) -> Result:
    """One mutant in ``copy``, which is left as it was found."""
    saved = {p: (copy / p).read_text() for p in (mutant.path, "mixfs_torch/kernels/twins.py")
             if (copy / p).is_file()}
    try:
        reason = apply(copy, mutant)
        if reason is not None:
            return Result(mutant, "stale", reason)
        if mutant.path.endswith(".py") and not args.keep_fingerprints:
            refingerprint(copy, env)
        built = subprocess.run([sys.executable, "-c", _BUILDS], cwd=copy, env=env,
                               capture_output=True, text=True)
        if built.returncode != 0:  # else the compiled tests would skip, and catch nothing
            return Result(mutant, "error", "the kernels do not build: "
                          + " ".join(built.stderr.strip().splitlines()[-2:])[-300:])
        while True:
            with lock:
                deselect = sorted(known_bad)
            rc, output = run_tests(copy, env, quick_tests(deselect, args.pytest), mutant.first,
                                    args.timeout)
            if rc is None:
                return Result(mutant, "timeout", f"over {args.timeout:.0f} s")
            if rc == 0:
                return Result(mutant, "SURVIVED")
            failed = first_failure(output)
            if rc < 0 or (failed is None and rc == 1):
                return Result(mutant, "caught", f"a crash (exit status {rc})")
            if failed is None:
                tail = " ".join(output.strip().splitlines()[-3:])
                return Result(mutant, "error", f"pytest exit status {rc}: {tail[-300:]}")
            # does the test fail without the mutant too?
            mutated = {p: (copy / p).read_text() for p in saved}
            for p, text in saved.items():
                (copy / p).write_text(text)
            clean_rc, _ = run_tests(copy, env, [sys.executable, "-m", "pytest", "-q", "-p",
                                                 "no:cacheprovider", failed], (), args.timeout)
            for p, text in mutated.items():
                (copy / p).write_text(text)
            if clean_rc == 0:
                return Result(mutant, "caught", failed)
            with lock:
                known_bad.add(failed)
            print(f"  ({failed} fails without any mutant: left out, and {mutant.name} again)",
                  flush=True)
    except (OSError, RuntimeError, subprocess.SubprocessError) as err:
        return Result(mutant, "error", str(err))
    finally:
        for p, text in saved.items():
            (copy / p).write_text(text)


def run(mutants: list[Mutant], args: argparse.Namespace) -> list[Result]:
    cache = Path(tempfile.mkdtemp(prefix="mixfs-mutants-cache-"))
    copies = [Path(tempfile.mkdtemp(prefix="mixfs-mutants-")) for _ in range(args.jobs)]
    for copy in copies:
        make_copy(ROOT, copy)
    free = list(copies)
    lock, known_bad = threading.Lock(), set()
    results: list[Result | None] = [None] * len(mutants)

    def one(index: int) -> None:
        with lock:
            copy = free.pop()
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(copy), str(copy / "tools")]),
               "MIXFS_TORCH_CACHE": str(cache), "PYTHONDONTWRITEBYTECODE": "1"}
        start = time.perf_counter()
        try:
            result = try_mutant(mutants[index], copy, env, args, known_bad, lock)
        finally:
            with lock:
                free.append(copy)
        result.seconds = time.perf_counter() - start
        results[index] = result
        print(f"{result.mutant.name}: {result.outcome} {result.by} ({result.seconds:.0f} s)",
              flush=True)

    try:
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            list(pool.map(one, range(len(mutants))))
    finally:
        if not args.keep:
            for path in (*copies, cache):
                shutil.rmtree(path, ignore_errors=True)
        else:
            print("kept:", *copies, cache)
    if known_bad:
        print("tests that fail without any mutant (left out):", *sorted(known_bad))
    return [r for r in results if r is not None]


def table(results: list[Result], markdown: bool) -> str:
    rows = [(r.mutant.name, r.mutant.what, r.outcome, r.by, f"{r.seconds:.0f}")
            for r in results]
    head = ("mutant", "the bug", "result", "caught by", "s")
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
        lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(row[i]) for row in [head, *rows]) for i in range(len(head))]
    widths[1] = min(widths[1], 60)
    return "\n".join("  ".join(c[:widths[i]].ljust(widths[i]) for i, c in enumerate(row))
                     for row in [head, *rows])


def select(names: list[str] | None) -> list[Mutant]:
    if not names:
        return list(MUTANTS)
    chosen = [m for m in MUTANTS if any(m.name == n or m.name.startswith(n) for n in names)]
    unknown = [n for n in names if not any(m.name == n or m.name.startswith(n) for m in MUTANTS)]
    if unknown:
        raise SystemExit(f"no mutant named {', '.join(unknown)} (see --list)")
    return chosen


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--list", action="store_true", help="list the mutants and stop")
    parser.add_argument("--only", nargs="+", metavar="NAME",
                        help="these mutants only (a name, or the start of names)")
    parser.add_argument("-j", "--jobs", type=int, default=1,
                        help="mutants at a time, each in its own copy (default 1)")
    parser.add_argument("--timeout", type=float, default=3600,
                        help="seconds for one mutant's tests (default 3600)")
    parser.add_argument("--keep-fingerprints", action="store_true",
                        help="leave the twins' fingerprints as they are after a torch mutant")
    parser.add_argument("--keep", action="store_true", help="keep the scratch copies")
    parser.add_argument("--markdown", action="store_true", help="the table in Markdown")
    parser.add_argument("--pytest", nargs=argparse.REMAINDER, default=[],
                        help="more arguments for pytest (last)")
    args = parser.parse_args(argv)
    mutants = select(args.only)
    if args.list:
        for m in mutants:
            text = (ROOT / m.path).read_text() if (ROOT / m.path).is_file() else ""
            state = "applies" if all(text.count(old) == 1 for old, _ in m.edits) else "STALE"
            print(f"{m.name:36} {state:8} {m.path:34} {m.what}")
        return 0
    start = time.perf_counter()
    results = run(mutants, args)
    print()
    print(table(results, args.markdown))
    caught = sum(r.outcome == "caught" for r in results)
    print(f"\n{caught} of {len(results)} caught in {time.perf_counter() - start:.0f} s; "
          + ", ".join(f"{sum(r.outcome == o for r in results)} {o}"
                      for o in ("SURVIVED", "stale", "timeout", "error")))
    return 0 if caught == len(results) else 1


# --- as a pytest plugin (``-p mutants``): the tests a mutant most likely breaks first ---------

def pytest_collection_modifyitems(session, config, items) -> None:
    first = [f for f in os.environ.get(FIRST_ENV, "").split(",") if f]
    if not first:
        return

    def rank(item) -> int:
        for n, prefix in enumerate(first):
            if item.nodeid == prefix or item.nodeid.startswith(prefix + "::") or \
                    item.nodeid.startswith(prefix.rstrip("/") + "/"):
                return n
        return len(first)

    items.sort(key=rank)  # stable: each file's own order is kept


if __name__ == "__main__":
    sys.exit(main())
