"""Bus layer without processes: keys, config, Zenoh config, inboxes, codecs."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from forksight.bus import codec
from forksight.bus.config import load_config
from forksight.bus.keys import Keys, fleet, parse
from forksight.bus.qos import Inbox, Msg
from forksight.bus.session import zenoh_config
from forksight.errors import InputError
from forksight.formats import LaserScan
from forksight.messages import Decision, PickDecision


def test_keys_and_parse():
    k = Keys("site1", "agv7")
    assert k.scan == "forksight/site1/agv/agv7/sensor/scan"
    assert k.alive("laser") == "forksight/site1/agv/agv7/alive/laser"
    assert parse(k.ident_fused) == ("site1", "agv7", "ident/fused")
    assert fleet("site1", "ident/*") == "forksight/site1/agv/*/ident/*"
    for bad in ("", "a/b", "x*", "q?"):
        with pytest.raises(ValueError):
            Keys("s", bad)
    with pytest.raises(ValueError):
        parse("other/thing")


def test_config_layers(tmp_path, monkeypatch):
    p = tmp_path / "c.yaml"
    p.write_text("site: s2\nlaser: {scans: 5}\n")
    monkeypatch.setenv("FORKSIGHT_CONNECT", "tcp/10.0.0.1:7447")
    cfg = load_config(p, agv="a9")
    assert cfg["site"] == "s2" and cfg["agv"] == "a9" and cfg["laser"]["scans"] == 5
    assert cfg["laser"]["profile"] == "epal"  # default kept under a partial section
    assert cfg["zenoh"]["connect"] == ["tcp/10.0.0.1:7447"]
    assert load_config(p, connect="tcp/1.2.3.4:1")["zenoh"]["connect"] == ["tcp/1.2.3.4:1"]
    p.write_text("nonsense_section: 1\n")
    with pytest.raises(InputError, match="unknown config section"):
        load_config(p)
    with pytest.raises(InputError, match="endpoint"):
        load_config(None, connect="localhost")


@pytest.mark.parametrize("base", [None, "deploy/zenoh/client.json5"])
def test_zenoh_config_has_explicit_endpoints_and_no_multicast(base):
    c = zenoh_config("client", ["tcp/127.0.0.1:17000"], [], base)
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:17000"]
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("mode")) == "client"
    r = zenoh_config("router", [], ["tcp/127.0.0.1:17001"], "deploy/zenoh/router.json5")
    assert json.loads(r.get_json("listen/endpoints")) == ["tcp/127.0.0.1:17001"]
    assert json.loads(r.get_json("scouting/multicast/enabled")) is False
    with pytest.raises(ValueError):
        zenoh_config("satellite")


def _msg(i: int) -> Msg:
    return Msg("k", str(i).encode(), "", None, "PUT")


def test_ring_inbox_keeps_newest_and_fifo_keeps_all():
    ring, fifo = Inbox(size=3, ring=True), Inbox(ring=False)
    for i in range(10):
        ring.put(_msg(i))
        fifo.put(_msg(i))
    assert [m.payload for m in ring.drain()] == [b"7", b"8", b"9"]
    assert len(fifo.drain()) == 10
    assert ring.get(timeout=0.01) is None


def test_inbox_get_wakes_on_put_from_another_thread():
    box = Inbox(ring=False)
    threading.Timer(0.05, lambda: box.put(_msg(1))).start()
    assert box.get(timeout=5.0).payload == b"1"


def test_codecs_round_trip():
    scan = LaserScan(ranges=np.array([1.0, np.nan, 2.5]), start_angle=-0.1, end_angle=0.1, t_ns=7)
    data, enc = codec.encode_scan(scan)
    assert "foxglove.LaserScan" in str(enc)
    back = codec.decode_scan(data)
    assert back.id == scan.id and np.isnan(back.ranges[1]) and back.ranges[2] == 2.5
    d = PickDecision(request_id="r", decision=Decision.NO_PALLET)
    data, enc = codec.encode_model(d)
    assert codec.schema_of(str(enc)) == "forksight.PickDecision"
    assert codec.decode_model(data, PickDecision) == d
