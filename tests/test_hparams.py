"""What TensorBoard's HParams tab gets from the jobs of a sweep: every job's swept keys and both
metrics, read back with TensorBoard's own reader, and the columns its table shows at first (the
swept keys and the seed among the five hparams, then both metrics), asked of its own backend."""

from __future__ import annotations

import helpers
import pytest
from tensorboard.backend.event_processing import data_provider, plugin_event_multiplexer
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.context import RequestContext
from tensorboard.plugins.base_plugin import TBContext
from tensorboard.plugins.hparams import (
    api_pb2,
    backend_context,
    get_experiment,
    list_session_groups,
    plugin_data_pb2,
)

from mixfs_torch.app import Job
from mixfs_torch.experiments.control import train
from mixfs_torch.logging import SHOWN_HPARAMS

# one worker for them all under xdist: the two jobs of the module's sweep run once
pytestmark = pytest.mark.xdist_group("hparams")

METRICS = ["hparams/auc", "hparams/last20_return"]
#: two jobs of a sweep over alpha and seed: their folder and overrides
JOBS = {"alpha=0.05/seed=0": ["alpha=0.05", "seed=0"],
        "alpha=0.1/seed=1": ["alpha=0.1", "seed=1"]}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """The folder of the two jobs, and each job's ``metrics.json`` by its folder."""
    root = tmp_path_factory.mktemp("sweep")
    done = {}
    for name, overrides in JOBS.items():
        cfg = helpers.compose("navigate", *overrides, runs=1, episodes=2, tensorboard=True)
        done[name] = train(cfg, job=Job(root / name, overrides=list(overrides)))
    return root, done


def hparams_data(job_dir) -> tuple[EventAccumulator, dict[str, plugin_data_pb2.HParamsPluginData]]:
    (event_file,) = job_dir.glob("events.out.tfevents.*")
    events = EventAccumulator(str(event_file))
    events.Reload()
    return events, {tag: plugin_data_pb2.HParamsPluginData.FromString(raw)
                    for tag, raw in events.PluginTagToContent("hparams").items()}


@pytest.mark.parametrize("name", list(JOBS))
def test_every_job_logs_its_swept_keys_and_both_metrics(sweep, name):
    root, metrics = sweep
    events, data = hparams_data(root / name)
    experiment = data["_hparams_/experiment"].experiment
    start = data["_hparams_/session_start_info"].session_start_info
    assert data["_hparams_/session_end_info"].session_end_info.status == api_pb2.STATUS_SUCCESS

    alpha, seed = (float(o.split("=")[1]) for o in JOBS[name])
    assert start.hparams["alpha"].number_value == alpha
    assert start.hparams["seed"].number_value == seed
    assert start.hparams["runs"].number_value == 1 and start.hparams["episodes"].number_value == 2
    assert start.hparams["agent"].string_value == "Dyna-MG(MixFS)"
    assert start.hparams["task.map"].string_value == metrics[name]["task"]["map"]
    # the experiment names every hparam of the session, each with the type of its value
    kinds = {"number_value": api_pb2.DATA_TYPE_FLOAT64, "string_value": api_pb2.DATA_TYPE_STRING,
             "bool_value": api_pb2.DATA_TYPE_BOOL}
    infos = {info.name: info for info in experiment.hparam_infos}
    assert set(infos) == set(start.hparams)
    for key, value in start.hparams.items():
        assert infos[key].type == kinds[value.WhichOneof("kind")], key
    assert infos["agent.reward_sources"].type == api_pb2.DATA_TYPE_BOOL

    assert [m.name.tag for m in experiment.metric_infos] == METRICS
    (auc,) = events.Scalars("hparams/auc")
    assert auc.value == pytest.approx(metrics[name]["auc_mean"], rel=1e-6)
    last = [sum(r[-20:]) / len(r[-20:]) for r in metrics[name]["returns"]]
    (tail,) = events.Scalars("hparams/last20_return")
    assert tail.value == pytest.approx(sum(last) / len(last), rel=1e-6)


@pytest.mark.parametrize("name", list(JOBS))
def test_the_first_keys_are_marked_to_show_and_none_has_a_domain(sweep, name):
    root, _ = sweep
    _, data = hparams_data(root / name)
    infos = data["_hparams_/experiment"].experiment.hparam_infos
    # the order control.hparams gives: the seed, the other overrides, the label, the sizes, ...
    assert [info.name for info in infos[:SHOWN_HPARAMS]] == [
        "seed", "alpha", "agent", "runs", "episodes"]
    assert [info.differs for info in infos] == [i < SHOWN_HPARAMS for i in range(len(infos))]
    # a job's own values as the domain would be the only ones the tab's filters offer
    for info in infos:
        assert info.WhichOneof("domain") is None, info.name


def backend(root):
    """TensorBoard's HParams backend over ``root``, as ``tensorboard --logdir root`` has it."""
    multiplexer = plugin_event_multiplexer.EventMultiplexer()
    multiplexer.AddRunsFromDirectory(str(root))
    multiplexer.Reload()
    provider = data_provider.MultiplexerDataProvider(multiplexer, str(root))
    return backend_context.Context(TBContext(logdir=str(root), multiplexer=multiplexer,
                                             data_provider=provider))


def test_the_table_shows_the_swept_keys_the_seed_and_both_metrics(sweep):
    root, metrics = sweep
    context, ctx = backend(root), RequestContext()
    # what the browser asks for (it asks for up to 1000 hparams)
    experiment = get_experiment.Handler(
        ctx, context, "", api_pb2.GetExperimentRequest(hparams_limit=1000)).run()
    # the table ticks the first five hparams, the differing ones first, and up to five metrics
    shown = [info.name for info in sorted(experiment.hparam_infos,
                                          key=lambda info: not info.differs)][:SHOWN_HPARAMS]
    assert {"alpha", "seed"} <= set(shown), shown
    assert [m.name.tag for m in experiment.metric_infos] == METRICS
    assert len(experiment.hparam_infos) > 20  # the identity and the task too, to tick by hand

    # one row per job, with its values and both metrics
    request = api_pb2.ListSessionGroupsRequest(
        col_params=[*(api_pb2.ColParams(hparam=name) for name in shown),
                    *(api_pb2.ColParams(metric=api_pb2.MetricName(tag=t)) for t in METRICS)],
        allowed_statuses=[api_pb2.STATUS_SUCCESS], start_index=0, slice_size=100)
    groups = list_session_groups.Handler(ctx, context, "", request).run().session_groups
    assert sorted(g.name for g in groups) == sorted(JOBS)
    for group in groups:
        alpha, seed = (float(o.split("=")[1]) for o in JOBS[group.name])
        assert group.hparams["alpha"].number_value == alpha
        assert group.hparams["seed"].number_value == seed
        values = {m.name.tag: m.value for m in group.metric_values}
        assert set(values) == set(METRICS)
        assert values["hparams/auc"] == pytest.approx(metrics[group.name]["auc_mean"], rel=1e-6)
