"""The companion's direct AIS input: published sentences, multi-part assembly, not-available values, dating."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from pyais import decode, encode_dict

from companion.link.ais_nmea import (
    MPS_PER_KNOT, AisPosition, AisStatic, NmeaAisContacts, NmeaAisParser, report_age_s,
)
from companion.link.decode import ais_report
from companion.link.settings import LinkSettings

PUBLISHED = {s["name"]: s for s in tomllib.loads(
    (Path(__file__).resolve().parents[3] / "fixtures" / "aivdm" / "published.toml").read_text())["sentence"]}
SETTINGS = LinkSettings()


def feed_all(parser: NmeaAisParser, lines) -> list:
    out = []
    for line in lines:
        out += parser.feed(line)
    return out


POSITION_FIXTURES = [n for n, s in PUBLISHED.items() if s["expected"]["msg_type"] in (1, 2, 3, 18, 19, 27)
                     and s["expected"].get("lat") != 91.0]


@pytest.mark.parametrize("name", POSITION_FIXTURES)
def test_that_each_published_position_report_decodes_to_its_published_fields_in_si(name):
    s, e = PUBLISHED[name], PUBLISHED[name]["expected"]
    [p] = [x for x in feed_all(NmeaAisParser(), s["lines"]) if isinstance(x, AisPosition)]
    assert (p.mmsi, p.msg_type) == (e["mmsi"], e["msg_type"])
    assert p.own_ship is s["lines"][0].startswith("!AIVDO")
    assert p.lat_deg == pytest.approx(e["lat"], abs=2e-6) and p.lon_deg == pytest.approx(e["lon"], abs=2e-6)
    if "speed" in e:
        assert p.sog_mps == pytest.approx(e["speed"] * 1852 / 3600, abs=1e-9)
    if "course" in e:
        assert math.degrees(p.cog_rad) == pytest.approx(e["course"], abs=1e-9)
    if "heading" in e:
        assert (p.heading_rad is None) if e["heading"] == 511 else \
            math.degrees(p.heading_rad) == pytest.approx(e["heading"])
    assert p.utc_second == e.get("second")        # type 27 has no UTC second: None
    if "accuracy" in e:                           # the accuracy bit: 1 high (<= 10 m), 0 low (> 10 m)
        assert p.accurate is bool(e["accuracy"])


@pytest.mark.parametrize("name, dims, ship", [
    ("type5_two_fragments", (225, 70, 1, 31), "EVER DIADEM"),
    ("type19_class_b_extended", (5, 21, 4, 4), "CAPT.J.RIMES"),
    ("type24_part_b", (0, 15, 0, 5), None),
    ("type24_part_a", None, "PROGUY"),
])
def test_that_published_static_data_gives_the_published_dimensions_and_name(name, dims, ship):
    [st] = [x for x in feed_all(NmeaAisParser(), PUBLISHED[name]["lines"]) if isinstance(x, AisStatic)]
    assert st.mmsi == PUBLISHED[name]["expected"]["mmsi"]
    assert st.dimensions_m == dims and st.name == ship


def test_that_the_published_all_not_available_report_gives_no_position_and_is_counted():
    parser = NmeaAisParser()
    assert feed_all(parser, PUBLISHED["type18_all_not_available_aivdo"]["lines"]) == []
    assert parser.counters["not_available.lat"] == 1


def _type1(**kw):
    data = {"msg_type": 1, "mmsi": 232000001, "lat": 50.1, "lon": -1.2, "speed": 10.0, "course": 90.0,
            "heading": 95, "second": 12}
    data.update(kw)
    return encode_dict(data, talker_id="AI", sentence_type="VDM", radio_channel="B")


@pytest.mark.parametrize("field, value, attr", [
    ("speed", 102.3, "sog_mps"), ("course", 360.0, "cog_rad"), ("heading", 511, "heading_rad"),
    ("second", 60, "utc_second"), ("second", 63, "utc_second"),
])
def test_that_each_not_available_value_becomes_none_and_the_rest_is_kept(field, value, attr):
    [p] = feed_all(NmeaAisParser(), _type1(**{field: value}))
    assert getattr(p, attr) is None
    assert p.lat_deg == pytest.approx(50.1, abs=2e-6)
    others = {"sog_mps", "cog_rad", "heading_rad", "utc_second"} - {attr}
    assert all(getattr(p, o) is not None for o in others)


@pytest.mark.parametrize("field, value", [("lat", 91.0), ("lon", 181.0)])
def test_that_a_report_without_a_position_is_dropped_and_counted(field, value):
    parser = NmeaAisParser()
    assert feed_all(parser, _type1(**{field: value})) == []
    assert parser.counters[f"not_available.{field}"] == 1


def test_that_type27_not_available_speed_and_course_use_its_own_sentinels():
    lines = encode_dict({"msg_type": 27, "mmsi": 232000002, "lat": 10.0, "lon": 20.0, "speed": 63, "course": 511},
                        talker_id="AI", sentence_type="VDM", radio_channel="A")
    [p] = feed_all(NmeaAisParser(), lines)
    assert p.sog_mps is None and p.cog_rad is None and p.lat_deg == pytest.approx(10.0, abs=1e-3)


def test_that_interleaved_fragments_on_two_channels_assemble_into_two_messages():
    # gpsd test/sample.aivdm "Channel multiplexing test": two type 5 groups, fragments interleaved
    lines = ["!AIVDM,2,1,6,B,542M92h00001@<7;?G0PD4i@R0<tqA8tj37>220o0h:2240Ht50000000000,0*3B",
             "!AIVDM,2,1,2,A,542M92h00001@<7;?G0PD4i@R0<tqA8tj37>220o0h:2240Ht500000000000000,0*3C",
             "!AIVDM,2,2,2,A,0000002,2*24",
             "!AIVDM,2,2,6,B,00000000000,2*21"]
    parser = NmeaAisParser()
    got = [feed_all(parser, [line]) for line in lines]
    assert [len(g) for g in got] == [0, 0, 1, 1]
    # each is what pyais makes of its two fragments side by side (the interleaving changed nothing)
    for g, pair in ((got[2], lines[1:3]), (got[3], [lines[0], lines[3]])):
        whole = decode(*pair)
        assert g[0].mmsi == whole.mmsi and g[0].name == whole.shipname
        assert g[0].dimensions_m == (whole.to_bow, whole.to_stern, whole.to_port, whole.to_starboard)


def test_that_fragments_out_of_order_still_assemble():
    # pyais tests/test_decode.py test_decode_out_of_order: part 2 first, MMSI 368060190
    lines = ["!AIVDM,2,2,4,A,000000000000000,2*20",
             "!AIVDM,2,1,4,A,55O0W7`00001L@gCWGA2uItLth@DqtL5@F22220j1h742t0Ht0000000,0*08"]
    parser = NmeaAisParser()
    assert feed_all(parser, lines[:1]) == []
    [st] = feed_all(parser, lines[1:])
    assert st.mmsi == 368060190


def test_that_a_reused_group_id_drops_the_stale_fragment_and_bad_lines_are_counted():
    s5 = PUBLISHED["type5_two_fragments"]["lines"]
    parser = NmeaAisParser()
    bad_checksum = PUBLISHED["type1_moving"]["lines"][0][:-2] + "00"
    out = feed_all(parser, [s5[0], s5[0], s5[1], bad_checksum, "$GPGGA,1,2,3*00", "garbage", ""])
    assert len(out) == 1 and out[0].mmsi == 351759000
    c = parser.counters
    assert (c["fragments_dropped"], c["bad_checksum"], c["not_ais"], c["lines"]) == (1, 1, 2, 6)


def test_that_too_many_unfinished_groups_drop_the_oldest():
    parser = NmeaAisParser()
    first = PUBLISHED["type5_two_fragments"]["lines"][0]
    feed_all(parser, [first])
    for k in range(20):   # first fragments of 20 other groups: channel B, two talkers, ids 0-9
        feed_all(parser, encode_dict({"msg_type": 5, "mmsi": 232000100 + k, "shipname": "X"},
                                     talker_id="AI" if k < 10 else "BS", sentence_type="VDM", radio_channel="B",
                                     seq_id=k % 10)[:1])
    assert parser.counters["fragments_dropped"] == 21 - 16
    assert feed_all(parser, PUBLISHED["type5_two_fragments"]["lines"][1:]) == []   # its group is gone


@pytest.mark.parametrize("second, now, age, dated", [
    (33, 120 + 35.2, 1.7, True),      # fix in second 33 (mid 33.5), 35.2 now
    (59, 180 + 0.3, 0.8, True),       # across the minute
    (34, 120 + 34.1, 0.0, True),      # fix this very second: not negative
    (36, 120 + 35.2, 0.0, True),      # receiver clock a little behind: clamped
    (10, 120 + 45.0, 0.0, False),     # 34.5 s: cannot be told from a clock error
    (None, 100.0, 0.0, False),
    (12, None, 0.0, False),           # no UTC on our side
])
def test_the_age_of_a_report_from_its_utc_second(second, now, age, dated):
    got_age, got_dated = report_age_s(second, now)
    assert got_age == pytest.approx(age) and got_dated is dated


def test_that_a_contact_gets_the_latest_dimensions_of_its_mmsi_and_its_centre_is_offset():
    contacts, parser = NmeaAisContacts(SETTINGS), NmeaAisParser()
    for item in feed_all(parser, PUBLISHED["type5_two_fragments"]["lines"]):
        assert contacts.update(item, None) is None
    [pos] = feed_all(parser, _type1(mmsi=351759000, heading=90, course=90.0, speed=10.0, second=12))
    c = contacts.update(pos, utc_now_s=60 * 1000 + 14.5)
    assert c.mmsi == 351759000 and c.age_s == pytest.approx(2.0)
    # A+B = 295 m long, C+D = 32 m wide: r = 147.5 m, centre (225 - 70) / 2 = 77.5 m ahead, (31 - 1) / 2 = 15 m
    assert c.hull_radius_m == pytest.approx(147.5)
    assert c.disc_radius_m == pytest.approx(147.5 + SETTINGS.ais_safety_margin_m)
    assert np.allclose(c.centre_offset_body_m, [77.5, 15.0])
    # heading east: the centre is 77.5 m east and 15 m south of the antenna
    rep = ais_report(c, lambda lat, lon: (0.0, 0.0), 100.0, SETTINGS)
    assert np.allclose(rep.pos_ned_m, [-15.0, 77.5])
    assert rep.t_s == pytest.approx(98.0)
    assert np.allclose(rep.vel_ned_mps, [0.0, 10.0 * MPS_PER_KNOT], atol=1e-9)


def test_that_a_contact_without_static_data_gets_the_default_hull():
    c = NmeaAisContacts(SETTINGS).update(feed_all(NmeaAisParser(), _type1())[0], None)
    assert c.hull_radius_m == SETTINGS.ais_default_hull_radius_m and not c.centre_offset_body_m.any()
    assert c.age_s == 0.0


def test_that_own_ship_reports_are_never_contacts_not_even_when_repeated_as_aivdm():
    contacts, parser = NmeaAisContacts(SETTINGS), NmeaAisParser()
    [own] = feed_all(parser, PUBLISHED["type27_own_ship_aivdo"]["lines"])
    assert own.own_ship and contacts.update(own, None) is None and contacts.own_mmsi == 1234567
    [again] = feed_all(parser, _type1(mmsi=1234567))
    assert contacts.update(again, None) is None
    assert contacts.counters == {"own_ship": 1, "own_ship_repeated": 1}


def test_that_a_missing_course_falls_back_to_the_heading_with_its_wider_sigma_and_no_speed_gives_no_velocity():
    contacts, parser = NmeaAisContacts(SETTINGS), NmeaAisParser()
    c = contacts.update(feed_all(parser, _type1(course=360.0, heading=0, speed=4.0))[0], None)
    assert np.allclose(c.vel_ned_mps, [4.0 * MPS_PER_KNOT, 0.0])
    cross = math.sqrt(c.vel_cov_ned_mps2[1, 1])
    assert cross == pytest.approx(4.0 * MPS_PER_KNOT * math.radians(SETTINGS.ais_heading_as_course_sigma_deg))
    c2 = contacts.update(feed_all(parser, _type1(speed=102.3))[0], None)
    assert c2.vel_ned_mps is None and c2.vel_cov_ned_mps2 is None
