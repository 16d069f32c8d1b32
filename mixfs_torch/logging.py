"""What a job leaves behind: TensorBoard event files, ``metrics.json`` and checkpoints."""

from __future__ import annotations

import io
import json
import logging
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import torch

log = logging.getLogger(__name__)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path`` and rename it over ``path``.

    A crash part-way leaves either the old file or the new one, never a truncated one.
    """
    atomic_write(path, lambda f: f.write(data))


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], Any]) -> None:
    """``write(f)`` into a temporary file beside ``path``, then rename it over ``path``: the
    atomic write of a file made by streaming into it (a checkpoint, without a copy of it in
    memory first)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file private (0600); give it the mode a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def link_file(source: str | os.PathLike, path: str | os.PathLike) -> bool:
    """``path`` made a second name of the file ``source`` (a hard link), atomically: a link
    beside ``path`` is renamed over it. False, with ``path`` left as it was, where the file
    system gives no hard links (the caller writes the file instead)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.link")
    try:
        tmp.unlink(missing_ok=True)
        os.link(source, tmp)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        return False
    return True


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """``obj`` as indented JSON, written atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=1) + "\n").encode())


class Writer:
    """A thin TensorBoard writer with the run dimension in mind.

    ``runs(tag, values, step)`` logs the mean over runs as ``tag`` and each run as
    ``tag/run_XX``, against one x-axis. ``log_dir=None`` gives a writer that records nothing.
    Every event goes through one ``torch.utils.tensorboard.FileWriter`` (``SummaryWriter``'s own
    writer of event files), as summaries made by ``torch.utils.tensorboard.summary`` and
    TensorBoard's protos: the events ``SummaryWriter`` would write, and several scalars in one.
    """

    def __init__(self, log_dir: str | os.PathLike | None, per_run: bool = True) -> None:
        self.per_run = per_run
        self._tb = None
        if log_dir is not None:
            from torch.utils.tensorboard import FileWriter

            self._tb = FileWriter(str(log_dir))

    def scalar(self, tag: str, value: float, step: int | None) -> None:
        if self._tb is not None:
            from torch.utils.tensorboard.summary import scalar

            self._tb.add_summary(scalar(tag, float(value)), step)

    def scalars(self, values: Mapping[str, float], step: int) -> None:
        """Several scalars at one step as a single event: TensorBoard shows each under its tag
        as if written one by one, and the job pays the cost of one event instead of one each
        (a job of 25 runs writes tens of thousands of per-run points)."""
        if self._tb is None or not values:
            return
        from tensorboard.compat.proto.summary_pb2 import Summary

        summary = Summary(value=[Summary.Value(tag=tag, simple_value=float(v))
                                 for tag, v in values.items()])
        self._tb.add_summary(summary, step)

    def runs(self, tag: str, values: torch.Tensor, step: int) -> None:
        """``values [R]``: their mean as ``tag`` and, with ``per_run``, each as ``tag/run_XX``."""
        if self._tb is None:
            return
        v = values.detach().double().cpu()
        self.scalar(tag, float(v.mean()), step)
        if self.per_run:
            for r, x in enumerate(v.tolist()):
                self.scalar(f"{tag}/run_{r:02d}", x, step)

    def text(self, tag: str, text: str) -> None:
        if self._tb is not None:
            from torch.utils.tensorboard.summary import text as text_summary

            self._tb.add_summary(text_summary(tag, text), None)

    def image(self, tag: str, image: Any, step: int) -> None:
        """A picture ``image [H, W, 3]`` (RGB, ``np.uint8``) as ``tag`` at ``step``, in
        TensorBoard's Images tab: the event ``add_image`` writes, encoded as PNG by Pillow at
        zlib's level 1 (its default, 6, took three times as long: 15 ms against 5 ms for a
        value picture, for files a fifth smaller)."""
        if self._tb is None:
            return
        from PIL import Image
        from tensorboard.compat.proto.summary_pb2 import Summary

        pixels = np.ascontiguousarray(image, dtype=np.uint8)
        buffer = io.BytesIO()
        Image.fromarray(pixels).save(buffer, format="PNG", compress_level=1)
        height, width, channels = pixels.shape
        picture = Summary.Image(height=height, width=width, colorspace=channels,
                                encoded_image_string=buffer.getvalue())
        self._tb.add_summary(Summary(value=[Summary.Value(tag=tag, image=picture)]), step)

    def hparams(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
        """HParams into this job's own run (so a sweep compares in the HParams tab), each metric
        as a scalar too, and the whole table as text (``hyperparameters``).

        ``hparams`` come in order of importance: the keys a sweep varies first. Every job of a
        sweep writes its own experiment summary and TensorBoard takes one of them for the whole
        tab; its table starts with five hparam columns (those marked as differing between jobs,
        then by name) and every metric. So the first ``SHOWN_HPARAMS`` keys are the ones marked,
        and no hparam has a domain: one job's values as the domain would leave the tab's filters
        only that job's values to choose from.
        """
        if self._tb is None:
            return
        clean = {k: _hparam_value(v) for k, v in hparams.items()}
        for summary in _hparams_summaries(clean, list(metrics)):
            self._tb.add_summary(summary)
        for k, v in metrics.items():
            self.scalar(k, v, None)
        rows = "\n".join(f"|{k}|{v}|" for k, v in clean.items())
        self.text("hyperparameters", f"|param|value|\n|-|-|\n{rows}")

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()


#: how many hparam columns TensorBoard's HParams table shows before any is ticked by hand
SHOWN_HPARAMS = 5


def _hparam_value(value: Any) -> bool | int | float | str:
    """A value as HParams takes it: a bool, a number or a string (anything else as its text)."""
    return value if isinstance(value, (bool, int, float, str)) else str(value)


def _hparams_summaries(hparams: Mapping[str, bool | int | float | str],
                       metrics: list[str]) -> list:
    """The experiment (the first ``SHOWN_HPARAMS`` keys marked ``differs``, no domains), the
    session's start (its values) and its end (success), as TensorBoard's HParams plugin reads
    them."""
    import time

    from tensorboard.compat.proto.summary_pb2 import Summary
    from tensorboard.plugins.hparams import api_pb2, metadata, plugin_data_pb2

    def kind(value: bool | int | float | str) -> str:
        return ("bool" if isinstance(value, bool) else
                "string" if isinstance(value, str) else "number")

    types = {"bool": api_pb2.DATA_TYPE_BOOL, "number": api_pb2.DATA_TYPE_FLOAT64,
             "string": api_pb2.DATA_TYPE_STRING}
    experiment = api_pb2.Experiment(
        hparam_infos=[api_pb2.HParamInfo(name=k, type=types[kind(v)], differs=i < SHOWN_HPARAMS)
                      for i, (k, v) in enumerate(hparams.items())],
        metric_infos=[api_pb2.MetricInfo(name=api_pb2.MetricName(tag=tag)) for tag in metrics],
        time_created_secs=time.time())
    start = plugin_data_pb2.SessionStartInfo(start_time_secs=time.time())
    for k, v in hparams.items():
        setattr(start.hparams[k], f"{kind(v)}_value", v)
    end = plugin_data_pb2.SessionEndInfo(status=api_pb2.STATUS_SUCCESS, end_time_secs=time.time())
    data = [(metadata.EXPERIMENT_TAG, plugin_data_pb2.HParamsPluginData(experiment=experiment)),
            (metadata.SESSION_START_INFO_TAG,
             plugin_data_pb2.HParamsPluginData(session_start_info=start)),
            (metadata.SESSION_END_INFO_TAG,
             plugin_data_pb2.HParamsPluginData(session_end_info=end))]
    return [Summary(value=[Summary.Value(tag=tag,
                                         metadata=metadata.create_summary_metadata(content))])
            for tag, content in data]


def save_checkpoint(path: str | os.PathLike, state: Mapping[str, Any]) -> None:
    """``torch.save`` of tensors and plain containers, written atomically."""
    atomic_write(path, lambda f: torch.save(dict(state), f))


def load_checkpoint(path: str | os.PathLike,
                    map_location: torch.device | str | None = None) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``: tensors and plain containers only, so opening
    a file never runs code from it (a crafted pickle raises ``pickle.UnpicklingError``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    return torch.load(path, map_location=map_location, weights_only=True)
