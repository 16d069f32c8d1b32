"""A helper process that draws a job's value pictures while the job steps on.

Drawing one picture with matplotlib costs about 50 ms (the first, which imports matplotlib,
about 0.5 s): fifty batched steps of a Fig. 4 job. A thread cannot take that off the job, since
matplotlib holds the GIL. So ``Painter`` starts one process (this file as a script), which
imports neither torch nor this package (numpy, matplotlib and ``analysis/panels.py`` alone),
and hands it the panels the job has computed (``navigation.value_panel``); a thread of the job
waits for each picture, and the job takes the finished ones when it likes (``done``,
``finish``). The pictures are those the job would have drawn itself, pixel for pixel: the same
code draws them. It pays where a core is idle: ``images_by`` (``choices.ImagePainter``) says
when a job uses it.

Messages are pickles of plain values (dicts, strings, numpy arrays) on the helper's stdin and
stdout: ``{"task", "panel", "title", "dpi", "key"}`` in; ``{"key", "image", "layout"}`` or
``{"key", "error"}`` out. The helper ends when its stdin closes, so it never outlives its job.
"""

from __future__ import annotations

import importlib.util
import pickle
import queue
import subprocess
import sys
import threading
import traceback
from pathlib import Path
from typing import Any

#: how long ``finish`` waits for the pictures still being drawn, in seconds
FINISH_TIMEOUT = 120.0
PANELS = Path(__file__).resolve().parent.parent / "analysis" / "panels.py"


class PainterError(RuntimeError):
    """The helper could not start, died, or could not draw a picture (its traceback)."""


class Painter:
    """Draws ``panels.Pictures`` in a helper process, one at a time, in the order asked.

    ``draw(key, task, panel, title)`` queues one (``panel``: a ``panels.ValuePanel``) and
    returns at once; ``done()`` gives the pictures finished since, as ``(key, image)`` with
    ``image [H, W, 3]`` of ``np.uint8``; ``finish()`` waits for the rest. The helper keeps the
    layout of its first picture for the later ones (``layout``, as ``panels.places`` lists
    it), as ``Pictures`` does in one process. A helper that fails makes the next
    ``done`` or ``finish`` raise ``PainterError``, and what it has not drawn stays in
    ``unanswered()``; ``close()`` ends it. ``command`` starts some other helper (tests).
    """

    def __init__(self, dpi: int = 100, command: list[str] | None = None) -> None:
        self.dpi = int(dpi)
        self.layout: list = []
        self._asked: queue.Queue = queue.Queue()
        self._answers: queue.Queue = queue.Queue()
        self._unanswered: dict[Any, dict] = {}  # key: request, in the order asked
        self._proc = subprocess.Popen(command or helper_command(),
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._thread = threading.Thread(target=self._serve, name="painter", daemon=True)
        self._thread.start()

    def draw(self, key: Any, task: dict, panel, title: str) -> None:
        ask = {"key": key, "task": task, "panel": panel.to_dict(), "title": title,
               "dpi": self.dpi}
        self._unanswered[key] = ask
        self._asked.put(ask)

    @property
    def pending(self) -> int:
        """Pictures asked for and not yet given back."""
        return len(self._unanswered)

    def unanswered(self) -> list[dict]:
        """The requests not yet given back, in the order asked (after a ``PainterError``: what
        is left to draw some other way)."""
        return list(self._unanswered.values())

    def done(self) -> list[tuple[Any, Any]]:
        """The pictures finished so far and not yet given, in the order asked."""
        out = []
        while True:
            try:
                answer = self._answers.get_nowait()
            except queue.Empty:
                return out
            out.append(self._take(answer))

    def finish(self, timeout: float = FINISH_TIMEOUT) -> list[tuple[Any, Any]]:
        """Every picture still to come, waiting up to ``timeout`` seconds for each."""
        out = []
        while self._unanswered:
            try:
                answer = self._answers.get(timeout=timeout)
            except queue.Empty:
                raise PainterError(f"no picture from the helper in {timeout:g} s") from None
            out.append(self._take(answer))
        return out

    def _take(self, answer: dict) -> tuple[Any, Any]:
        if "error" in answer:
            raise PainterError(answer["error"])
        self._unanswered.pop(answer["key"], None)
        if not self.layout:
            self.layout = answer["layout"]
        return answer["key"], answer["image"]

    def _serve(self) -> None:
        # the job's thread: hand each request over and wait for its picture (blocking reads
        # and writes release the GIL, so the job steps on meanwhile)
        proc = self._proc
        try:
            while (ask := self._asked.get()) is not None:
                pickle.dump(ask, proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                proc.stdin.flush()
                self._answers.put(pickle.load(proc.stdout))
        except (OSError, EOFError, pickle.UnpicklingError) as e:
            self._answers.put({"key": None, "error": f"the helper ended ({e!r}); exit status "
                               f"{proc.poll()}"})
        finally:
            try:
                proc.stdin.close()
            except OSError:
                pass

    def close(self) -> None:
        """End the helper. Once it has drawn what was asked, it exits by itself when its input
        ends, and nobody waits for that; one with pictures still to draw is killed."""
        if self._unanswered:
            self._proc.kill()
        self._asked.put(None)
        self._thread.join(timeout=10)
        if self._proc.stdout is not None:
            self._proc.stdout.close()
        if self._unanswered:
            self._proc.wait()


def helper_command() -> list[str]:
    """How ``Painter`` starts its helper: this file as a script, so that the helper imports
    neither this package (its configs, Gymnasium, Hydra) nor torch."""
    return [sys.executable, str(Path(__file__).resolve())]


def load_panels():
    """``mixfs_torch.analysis.panels``, loaded from its file without the package."""
    spec = importlib.util.spec_from_file_location("mixfs_torch_panels", PANELS)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks itself up there
    spec.loader.exec_module(module)
    return module


def serve(inp, out) -> None:
    """The helper's loop: a picture for each request on ``inp`` until it ends."""
    panels = load_panels()
    pictures = None
    while True:
        try:
            ask = pickle.load(inp)
        except EOFError:
            return
        try:
            if pictures is None or (pictures.task, pictures.dpi) != (ask["task"], ask["dpi"]):
                pictures = panels.Pictures(ask["task"], ask["dpi"])
            image = pictures.draw(panels.ValuePanel(**ask["panel"]), ask["title"])
            answer = {"key": ask["key"], "image": image, "layout": pictures.layout}
        except Exception:
            answer = {"key": ask["key"], "error": traceback.format_exc()}
        pickle.dump(answer, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()


def main() -> None:
    """The helper: pictures for the requests on stdin, as pickles on stdout, until stdin ends.
    It runs at its job's priority: one at a lower priority left its pictures to the job's end,
    when the job waits for them (``images_by`` gives it a core of its own instead). Ctrl-C,
    which the terminal sends to the job and its helper alike, is the job's to act on: the
    helper goes on until the job closes its input."""
    import os
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
        del sys.path[0]  # run as a script: this folder's modules are no top-level modules
    # the pickles alone go to the job: whatever else is printed, by Python or by a library's C
    # code, goes to the job's stderr
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    serve(sys.stdin.buffer, out)


if __name__ == "__main__":
    main()
