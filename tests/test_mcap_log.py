"""The MCAP written by a run matches the log format of DESIGN.md, read back with mcap."""

import json

import pytest
from mcap.reader import make_reader
from support import PAPER

from controllers.comm.protocol import Command, Share, State, Truth
from orchestrator.run import RunOptions, run_scenario
from orchestrator.scenario import load_scenario

FIELDS = {
    "state": ["k", "t", "x", "y", "theta", "v", "omega", "vx", "vy"],
    "cmd": ["k", "t", "tau_l", "tau_r", "ux", "uy", "sx", "sy", "dhat_x", "dhat_y"],
    "share": ["k", "t", "x", "y", "vx", "vy", "ux", "uy", "dux", "duy", "dhat_x", "dhat_y"],
    "truth": ["k", "t", "delta_x", "delta_y", "ax", "ay"],
}


@pytest.fixture(scope="module")
def short_run(tmp_path_factory, fmu_path):
    sc = load_scenario(PAPER, ["simulation.duration=0.05"])
    result = run_scenario(
        sc, tmp_path_factory.mktemp("log"), RunOptions(mode="inprocess", scenario_file=PAPER)
    )
    return sc, result


def test_fields_match_the_protocol():
    for cls in (State, Command, Share, Truth):
        assert list(cls.field_names()) == FIELDS[cls.KIND]


def test_channels_schemas_and_messages(short_run):
    _, result = short_run
    with result.mcap.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
        topics = {c.topic: c for c in summary.channels.values()}
        expected = {f"/agent/{i}/{kind}" for i in (1, 2, 3, 4) for kind in FIELDS}
        assert expected | {"/diagnostics"} == set(topics)
        for topic, channel in topics.items():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            kind = topic.rsplit("/", 1)[-1]
            if kind in FIELDS:
                assert json.loads(schema.data)["required"] == FIELDS[kind]
        order = []
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            msg = json.loads(message.data)
            if channel.topic == "/diagnostics":
                continue
            assert list(msg) == FIELDS[channel.topic.rsplit("/", 1)[-1]]
            assert message.log_time == message.publish_time == round(msg["k"] * 0.001 * 1e9)
            assert msg["t"] == msg["k"] * 0.001
            order.append((msg["k"], channel.topic))
    steps = 51
    assert summary.statistics.message_count >= steps * 16
    # a fixed order per step: states, commands, shares, truths, each in agent order
    per_step = [f"/agent/{i}/{kind}" for kind in FIELDS for i in (1, 2, 3, 4)]
    assert order == [(k, topic) for k in range(steps) for topic in per_step]


def test_metadata_and_attachments(short_run, fmu_path):
    sc, result = short_run
    with result.mcap.open("rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert json.loads(meta["scenario"]["scenario"]) == sc.to_dict()
        versions = json.loads(meta["scenario"]["versions"])
        assert {"fmpy", "eclipse-zenoh", "mcap", "mode"} <= set(versions)
        attachments = {a.name: a for a in reader.iter_attachments()}
    assert attachments["scenario.toml"].data == PAPER.read_bytes()
    assert b"DiffDriveRobot" in attachments["modelDescription.xml"].data


def test_log_is_finished_when_a_run_is_interrupted(tmp_path, fmu_path):
    sc = load_scenario(PAPER, ["simulation.duration=1"])

    def interrupt(k, last):
        if k == 300:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_scenario(sc, tmp_path, RunOptions(mode="inprocess", progress=interrupt))
    with (tmp_path / "run.mcap").open("rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # summary and footer were written
        ks = [
            json.loads(m.data)["k"] for _, c, m in reader.iter_messages(topics=["/agent/1/state"])
        ]
    assert ks == list(range(301))
