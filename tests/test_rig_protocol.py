"""Protocol profiles (``[payload] protocol = "mavlink" | "villas"``): named fields, filters, one-line errors."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from hiltime import RigProfileError, load_rig, parse_rig
from hiltime.cli import main
from hiltime.rig import MessageSpec, RoundField

ROOT = Path(__file__).resolve().parents[1]
PX4 = ROOT / "rigs" / "px4-hil.toml"


def _doc(**payload_changes: object) -> dict:
    doc = tomllib.loads(PX4.read_text())
    for key, value in payload_changes.items():
        direction, _, name = key.partition("__")
        if not name:
            doc["payload"][direction] = value
        elif value is None:
            del doc["payload"][direction][name]
        else:
            doc["payload"][direction][name] = value
    return doc


def test_px4_profile_names_its_messages() -> None:
    rig = load_rig(PX4)
    assert rig.protocol == "mavlink"
    assert rig.messages is not None
    assert rig.messages.plant_to_controller == MessageSpec(
        message="HIL_SENSOR", round=RoundField("time_usec", "us"), sysid=1, compid=51)
    assert rig.messages.controller_to_plant.seq == "header"
    assert rig.sample_time_ns == 4_000_000


def test_raw_stays_the_default_and_unchanged() -> None:
    rig = load_rig(ROOT / "rigs" / "loopback.toml")
    assert rig.protocol == "raw" and rig.messages is None
    doc = tomllib.loads((ROOT / "rigs" / "loopback.toml").read_text())
    doc["payload"]["protocol"] = "raw"
    assert parse_rig(doc) == parse_rig(tomllib.loads((ROOT / "rigs" / "loopback.toml").read_text()))


def test_protocol_profile_round_trips(tmp_path: Path) -> None:
    rig = load_rig(PX4)
    out = tmp_path / "rig.toml"
    out.write_text(rig.to_toml())
    again = load_rig(out)
    assert again.messages == rig.messages and again.plant == rig.plant and again.sample_time_ns == rig.sample_time_ns


def test_round_of_is_exact_integer_arithmetic() -> None:
    f = RoundField("time_usec", "us")
    # 2**52 us is past float64's exact integers in ns; the round must still be exact
    big = 2**52 + 3 * 4_000
    assert f.round_of(big, 4_000_000) == (big * 1000) // 4_000_000
    assert RoundField("sequence", "count").round_of(17, 4_000_000) == 17


def test_villas_profile() -> None:
    doc = _doc(protocol="villas",
               plant_to_controller={"round": {"field": "sequence", "unit": "count"}},
               controller_to_plant={"round": {"field": "sequence", "unit": "count"}})
    rig = parse_rig(doc, "v.toml")
    assert rig.protocol == "villas" and rig.messages is not None
    assert rig.messages.plant_to_controller.message is None


@pytest.mark.parametrize(("changes", "expected"), [
    ({"protocol": "mavlink2"}, "v.toml: payload.protocol: must be one of raw, mavlink, villas, got 'mavlink2'"),
    ({"plant_to_controller__message": "HIL_SENSORS"}, "payload.plant_to_controller.message: must be one of HIL_SENSOR"),
    ({"plant_to_controller__message": None}, "payload.plant_to_controller.message: missing"),
    ({"plant_to_controller__round": None}, "payload.plant_to_controller.round: missing (the round key is required)"),
    ({"plant_to_controller__round": {"field": "xacc", "unit": "us"}},
     "payload.plant_to_controller.round.field: must be one of time_usec (in message HIL_SENSOR), got 'xacc'"),
    ({"plant_to_controller__round": {"field": "time_usec", "unit": "usec"}},
     "payload.plant_to_controller.round.unit: must be one of ns, us, ms, s, count, got 'usec'"),
    ({"plant_to_controller__round": {"field": "time_usec", "unit": "count"}}, "time_usec is a time: unit must be"),
    ({"plant_to_controller__round": {"offset": 0, "type": "u32"}}, "payload.plant_to_controller.round: must be a table { field, unit }"),
    ({"plant_to_controller__size": 48}, "payload.plant_to_controller.size: unknown key for protocol 'mavlink'"),
    ({"plant_to_controller__seq": "header"}, "payload.plant_to_controller.seq: only the controller's replies may take a seq"),
    ({"controller_to_plant__seq": "payload"}, "payload.controller_to_plant.seq: only the controller's replies"),
    ({"controller_to_plant__sysid": 256}, "payload.controller_to_plant.sysid: must be an integer in 0..255 (a MAVLink system id), got 256"),
    ({"controller_to_plant__compid": True}, "payload.controller_to_plant.compid: must be an integer in 0..255 (a MAVLink component id)"),
    ({"controller_to_plant": None}, "[payload.controller_to_plant]: missing table"),
    ({"extra": 1}, "payload.extra: unknown key"),
])
def test_bad_protocol_profiles_are_one_line_errors(changes: dict, expected: str) -> None:
    doc = _doc()
    for key, value in changes.items():
        direction, _, name = key.partition("__")
        if not name:
            if value is None:
                del doc["payload"][direction]
            else:
                doc["payload"][direction] = value
        elif value is None:
            del doc["payload"][direction][name]
        else:
            doc["payload"][direction][name] = value
    with pytest.raises(RigProfileError) as err:
        parse_rig(doc, "v.toml")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("v.toml: ")
    assert expected in msg


def test_villas_sequence_is_a_counter() -> None:
    doc = _doc(protocol="villas",
               plant_to_controller={"round": {"field": "sequence", "unit": "us"}},
               controller_to_plant={"round": {"field": "sequence", "unit": "count"}})
    with pytest.raises(RigProfileError, match="the VILLAS sequence is a counter"):
        parse_rig(doc, "v.toml")
    doc["payload"]["plant_to_controller"] = {"message": "HIL_SENSOR", "round": {"field": "sequence", "unit": "count"}}
    with pytest.raises(RigProfileError, match=r"payload.plant_to_controller.message: unknown key for protocol 'villas'"):
        parse_rig(doc, "v.toml")


def test_cli_reports_a_bad_protocol_profile_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(PX4.read_text().replace('protocol = "mavlink"', 'protocol = "mavlnk"'))
    rc = main(["simulate", str(bad), "--out", str(tmp_path / "o"), "--rounds", "10"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err[-1].startswith(f"hiltime: error: {bad}: payload.protocol: must be one of raw, mavlink, villas")


def test_raw_only_parts_refuse_a_protocol_profile_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["rig", "run", str(PX4), "--mode", "echo", "--out", str(tmp_path / "o"), "--duration", "1s"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err == [f"hiltime: error: {PX4}: payload.protocol: --mode echo needs a raw payload layout "
                   "(fields at offsets), this profile's protocol is 'mavlink'"]
