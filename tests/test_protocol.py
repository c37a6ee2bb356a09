import json
import random

import pytest

from controllers.comm.keys import Keys
from controllers.comm.protocol import (
    STEP_MESSAGES,
    Command,
    ProtocolError,
    Share,
    State,
)


@pytest.mark.parametrize("kind", STEP_MESSAGES)
def test_floats_round_trip_exactly(kind):
    rng = random.Random(7)
    n = len(kind.field_names()) - 2
    for _ in range(200):
        values = [rng.uniform(-1, 1) * 10 ** rng.randint(-300, 300) for _ in range(n)]
        msg = kind(rng.randint(0, 10**6), rng.random(), *values)
        assert kind.decode(msg.encode()) == msg


@pytest.mark.parametrize(
    "payload",
    [
        b"\xff\xfe garbage",
        b"[1, 2]",
        b'{"k": 1, "t": 0.0}',
        json.dumps({f: 1.0 for f in State.field_names()}).encode(),  # k not an int
        json.dumps({**{f: 1.0 for f in State.field_names()}, "k": -1}).encode(),
        json.dumps({**{f: 1.0 for f in State.field_names()}, "k": 1, "x": "1"}).encode(),
        json.dumps({**{f: 1.0 for f in State.field_names()}, "k": 1, "x": True}).encode(),
        b'{"k":1,"t":0,"x":NaN,"y":0,"theta":0,"v":0,"omega":0,"vx":0,"vy":0}',
        b'{"k":1,"t":0,"x":Infinity,"y":0,"theta":0,"v":0,"omega":0,"vx":0,"vy":0}',
        json.dumps({**{f: 1.0 for f in State.field_names()}, "k": 1, "extra": 1}).encode(),
    ],
)
def test_strict_decoding(payload):
    with pytest.raises(ProtocolError):
        State.decode(payload)


def test_encoding_refuses_nan():
    with pytest.raises(ValueError):
        Command(1, 0.0, float("nan"), 0, 0, 0, 0, 0, 0, 0).encode()


def test_keys_and_topics():
    keys = Keys("paper-1")
    assert keys.agent(3, "share") == "formation/paper-1/agent/3/share"
    assert keys.topic(keys.agent(3, "share")) == "/agent/3/share"
    assert keys.topic(keys.diagnostics) == "/diagnostics"
    assert keys.alive("agent/2") == "formation/paper-1/alive/agent/2"
    with pytest.raises(ValueError):
        Keys("a/b")
    with pytest.raises(ValueError):
        Keys("other").topic(keys.agent(1, "state"))


def test_schemas_list_every_field():
    schema = Share.json_schema()
    assert schema["required"] == list(Share.field_names())
    assert set(schema["properties"]) == set(Share.field_names())
    assert schema["properties"]["k"]["type"] == "integer"
