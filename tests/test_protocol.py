"""The codec against ARIA's own frames (vectors.json) and by property."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx import protocol as P
from p3dx.paths import fixture

VECTORS_PATH = fixture("protocol", "vectors.json")
SHARED_VECTORS = Path(__file__).resolve().parents[2] / "shared" / "protocol" / "vectors.json"
VECTORS = {v["name"]: bytes.fromhex(v["hex"]) for v in json.loads(VECTORS_PATH.read_text())}


def test_fixture_copy_matches_shared() -> None:
    if not SHARED_VECTORS.exists():
        pytest.skip("../shared is not on this machine; the fixture copy is used")
    assert json.loads(SHARED_VECTORS.read_text()) == json.loads(VECTORS_PATH.read_text())


# What each client frame is, as its name and description in vectors.json say.
EXPECTED_COMMANDS: dict[str, P.Command] = {
    "SYNC0": P.Pulse(), "SYNC1": P.Open(), "SYNC2": P.Close(),
    "OPEN_aria": P.Open(1), "OPEN_bare": P.Open(), "PULSE": P.Pulse(),
    "CLOSE_aria": P.Close(1), "CLOSE_bare": P.Close(),
    "ENABLE_1": P.Enable(1), "ENABLE_0": P.Enable(0), "CONFIG_1": P.ConfigRequest(1),
    "ENCODER_2": P.EncoderRequest(2), "IOREQUEST_2": P.IORequest(2),
    "HOSTBAUD_38400": P.HostBaud(2),
    "SONAR_1": P.Sonar(1), "SONAR_0": P.Sonar(0),
    "VEL_300": P.Vel(300), "VEL_-300": P.Vel(-300), "VEL_0": P.Vel(0),
    "RVEL_25": P.RVel(25), "RVEL_-25": P.RVel(-25),
    "VEL2_L5_R5": P.Vel2(5, 5), "VEL2_L-5_R10": P.Vel2(-5, 10), "VEL2_L10_R-5": P.Vel2(10, -5),
    "SETV_400": P.SetV(400), "SETA_300": P.SetA(300), "SETA_-300": P.SetA(-300),
    "SETRV_100": P.SetRV(100), "SETRA_100": P.SetRA(100), "SETRA_-100": P.SetRA(-100),
    "HEAD_90": P.Head(90), "HEAD_-90": P.Head(-90), "DHEAD_45": P.DHead(45),
    "MOVE_1000": P.Move(1000), "MOVE_-500": P.Move(-500), "SETO": P.SetO(), "STOP": P.Stop(),
    "ESTOP": P.EStop(), "BUMPSTALL_3": P.BumpStall(3), "DIGOUT_0x0F0F": P.DigOut(0x0F, 0x0F),
    "VEL_32767": P.Vel(32767), "VEL_-32767": P.Vel(-32767), "VEL_-32768": P.Vel(-32768),
    "SAY_2bytes": P.Say(bytes([0x14, 0x40]), nul=True),
    "SAY_2bytes_strN": P.Say(bytes([0x14, 0x40]), nul=False),
    "SIM_MESSAGE_hello": P.SimMessage(b"hello"), "TTY2_AB": P.Tty2(b"AB"),
    "SIM_SET_POSE_1000_-2000_-90": P.SimSetPose(1000, -2000, -90), "SIM_RESET": P.SimReset(),
    "SIM_STAT_2": P.SimStatRequest(2), "SIM_EXIT_0": P.SimExit(0),
    "SIM_LRF_ENABLE_1": P.SimLrfEnable(1),
}

EXPECTED_PACKETS: dict[str, object] = {
    "SYNC2_REPLY_mobilesim_p3dx": P.Sync2Reply("MobileSim", "Pioneer", "p3dx"),
    "SYNC2_REPLY_p3dx_sh": P.Sync2Reply("Pioneer3", "Pioneer", "p3dx-sh"),
    "ENCODER_0x90": P.EncoderPacket(123456, -654321),
}

EXPECTED_SIP_FIELDS: dict[str, dict[str, object]] = {
    "SIP_0x32_stationary_full": dict(
        packet_id=0x32, xpos=1000, ypos=2000, thpos=1024, l_vel=0, r_vel=0, battery=125,
        stall_bumpers=0, control=1024, flags=1, compass=0, sonar=(), grip_state=0, anport=0,
        analog=0, digin=0xFF, digout=0, battery_x10=125, charge_state=0, rotvel=0, fault_flags=0,
        lat_vel=None,
    ),
    "SIP_0x33_moving_2sonar_short": dict(
        packet_id=0x33, xpos=0x7FF0, ypos=16, thpos=-512, l_vel=-250, r_vel=-150, battery=130,
        stall_bumpers=0x0101, control=-512, flags=0x1F, compass=45, sonar=((3, 1500), (4, 5000)),
        grip_state=0, anport=0, analog=0, digin=0xFF, digout=0, battery_x10=None, rotvel=None,
    ),
    "SIP_0x32_minimal_core": dict(
        packet_id=0x32, xpos=0, ypos=0, thpos=0, l_vel=100, r_vel=100, battery=120,
        stall_bumpers=0, control=0, flags=1, compass=0, sonar=(), grip_state=None,
    ),
    "SIP_0x32_mobilesim_style": dict(
        packet_id=0x32, xpos=206, ypos=0xFF99, thpos=2048, l_vel=190, r_vel=210, battery=129,
        flags=0x1F, sonar=((0, 4999),), battery_x10=129, charge_state=0, rotvel=40,
        fault_flags=0, lat_vel=0, temperature=-127, state_of_charge=0, uc_time=None,
    ),
}

EXPECTED_CONFIG = dict(
    robot_type="Pioneer", subtype="p3dx", serial="SIM", rot_vel_top=300, trans_vel_top=2200,
    rot_accel_top=300, trans_accel_top=2000, pwm_max=400, name="MobileSim", sip_cycle=100,
    watchdog=2000, rot_vel_max=100, trans_vel_max=400, rot_accel=100, rot_decel=100,
    trans_accel=300, trans_decel=300, reset_baud=2, firmware_version="0.7",
    # MobileSim's packet ends at PowerbotChargeThreshold (field 57).
    pdb_port=None,
)


def test_every_vector_is_covered() -> None:
    covered = (set(EXPECTED_COMMANDS) | set(EXPECTED_PACKETS) | set(EXPECTED_SIP_FIELDS)
               | {"CONFIG_0x20_sim_p3dx"})
    assert covered == set(VECTORS)
    assert len(VECTORS) == 60


@pytest.mark.parametrize("name", sorted(EXPECTED_COMMANDS))
def test_command_vectors(name: str) -> None:
    frame = VECTORS[name]
    expected = EXPECTED_COMMANDS[name]
    assert P.decode_command(frame) == expected
    assert expected.encode() == frame


@pytest.mark.parametrize("step", [0, 1, 2])
def test_sync_is_bare_pulse_open_close(step: int) -> None:
    assert P.Sync(step).encode() == VECTORS[f"SYNC{step}"]


@pytest.mark.parametrize("name", sorted(EXPECTED_PACKETS))
def test_packet_vectors(name: str) -> None:
    frame = VECTORS[name]
    assert P.decode_packet(frame) == EXPECTED_PACKETS[name]
    assert EXPECTED_PACKETS[name].encode() == frame  # type: ignore[attr-defined]


@pytest.mark.parametrize("name", sorted(EXPECTED_SIP_FIELDS))
def test_sip_vectors(name: str) -> None:
    frame = VECTORS[name]
    sip = P.decode_packet(frame)
    assert isinstance(sip, P.Sip)
    for key, value in EXPECTED_SIP_FIELDS[name].items():
        assert getattr(sip, key) == value, key
    assert sip.encode() == frame


def test_config_vector() -> None:
    frame = VECTORS["CONFIG_0x20_sim_p3dx"]
    config = P.decode_packet(frame)
    assert isinstance(config, P.Config)
    for key, value in EXPECTED_CONFIG.items():
        assert getattr(config, key) == value, key
    assert config.extra == b""
    assert config.encode() == frame


def test_sync_replies_from_robot() -> None:
    assert P.decode_packet(VECTORS["SYNC0"]) == P.SyncReply(0)
    assert P.decode_packet(VECTORS["SYNC1"]) == P.SyncReply(1)


def test_checksum_worked_examples() -> None:
    assert P.checksum(bytes.fromhex("0b3b2c01")) == 0x373C
    assert P.checksum(bytes.fromhex("0f2b021440")) == 0x117F
    assert P.checksum(b"\x00") == 0
    assert P.make_frame(bytes.fromhex("0b3b2c01")) == bytes.fromhex("fafb060b3b2c01373c")


# ------------------------------------------------------------------------------------------
# Errors


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda: P.Vel(40000), ["Vel", "value", "40000", "-32768..32767"]),
        (lambda: P.Say(b"x" * 300), ["Say", "data", "300", "0..199"]),
        (lambda: P.Vel2(200, 0), ["Vel2", "left", "-128..127"]),
        (lambda: P.HostBaud(7), ["HostBaud", "0..4"]),
        (lambda: P.GetAux(-1), ["GetAux", "0..32767"]),
        (lambda: P.Sip(xpos=70000).encode(), ["xpos", "0..65535"]),
        (lambda: P.Config(robot_type="x", serial="y").encode(), ["serial", "subtype"]),
    ],
)
def test_out_of_range_values_name_field_and_range(make, words) -> None:
    with pytest.raises(ValueError) as info:
        make()
    for word in words:
        assert word in str(info.value)


@pytest.mark.parametrize(
    ("frame", "words"),
    [
        (b"\xfa\xfb\x03", ["short"]),
        (b"\xfb\xfa\x03\x00\x00\x00", ["header"]),
        (b"\xfa\xfb\x02\x00\x00\x00", ["count"]),
        (b"\xfa\xfb\x06\x0b\x3b\x2c\x01\x37\x3d", ["checksum", "373c"]),
        (b"\xfa\xfb\x07\x0b\x3b\x2c\x01\x37\x3c", ["length"]),
    ],
)
def test_decode_frame_errors_say_what_is_wrong(frame: bytes, words: list[str]) -> None:
    with pytest.raises(P.ProtocolError) as info:
        P.decode_frame(frame)
    for word in words:
        assert word in str(info.value)


def test_malformed_sip_is_a_protocol_error() -> None:
    # 19-byte core claiming 3 sonar readings but carrying none.
    body = bytes([0x32]) + bytes(18) + bytes([3])
    with pytest.raises(P.ProtocolError, match="sonar"):
        P.decode_packet(P.make_frame(body))


def test_firmware_tolerance() -> None:
    # An argument the command does not need is ignored; a malformed one too.
    assert P.decode_command(P.make_frame(b"\x1d\x3b\x01\x00")) == P.Stop()
    assert P.decode_command(P.make_frame(b"\x01\x99")) == P.Open()
    assert P.decode_command(P.make_frame(b"\x99\x01\x02")) == P.RawCommand(0x99, b"\x01\x02")
    with pytest.raises(P.ProtocolError, match="VEL"):
        P.decode_command(P.make_frame(b"\x0b\x3b"))


# ------------------------------------------------------------------------------------------
# Properties

s16 = st.integers(-32768, 32767)
u8 = st.integers(0, 255)
u16 = st.integers(0, 0xFFFF)


def command_strategy() -> st.SearchStrategy[P.Command]:
    options = []
    for cls in P.COMMANDS.values():
        if issubclass(cls, P.IntCommand):
            lo, hi = cls.value_range
            options.append(st.builds(cls, st.integers(lo, hi)))
        elif issubclass(cls, P.OptionalIntCommand):
            options.append(st.builds(cls, st.none() | s16))
        elif issubclass(cls, P.StrCommand):
            options.append(st.builds(cls, st.binary(max_size=P.MAX_STRING), st.booleans()))
        elif cls is P.Vel2:
            options.append(st.builds(cls, st.integers(-128, 127), st.integers(-128, 127)))
        elif cls in (P.DigOut, P.PtuPos):
            options.append(st.builds(cls, u8, u8))
        elif cls is P.SimSetPose:
            s32 = st.integers(-(2**31), 2**31 - 1)
            options.append(st.builds(cls, s32, s32, s32))
        else:
            options.append(st.just(cls()))
    unknown_numbers = st.integers(0, 255).filter(lambda n: n not in P.COMMANDS)
    options.append(st.builds(P.RawCommand, unknown_numbers, st.binary(max_size=60)))
    return st.one_of(options)


@given(command_strategy())
def test_command_round_trip(command: P.Command) -> None:
    frame = command.encode()
    assert P.decode_command(frame) == command
    assert P.Decoder("client").feed(frame) == [command]


@st.composite
def sips(draw) -> P.Sip:
    core = dict(
        packet_id=draw(st.sampled_from([0x32, 0x33])), xpos=draw(u16), ypos=draw(u16),
        thpos=draw(s16), l_vel=draw(s16), r_vel=draw(s16), battery=draw(u8),
        stall_bumpers=draw(u16), control=draw(s16), flags=draw(u16), compass=draw(u8),
        sonar=tuple(draw(st.lists(st.tuples(st.integers(0, 15), u16), max_size=16))),
    )
    ranges = {"B": u8, "b": st.integers(-128, 127), "H": u16, "h": s16,
              "I": st.integers(0, 2**32 - 1)}
    present = draw(st.integers(0, len(P.SIP_TAIL)))
    tail = {name: draw(ranges[fmt]) for name, fmt in P.SIP_TAIL[:present]}
    # Trailing bytes that do not make a whole next field are kept as they are.
    extra = b""
    if present < len(P.SIP_TAIL):
        size = {"B": 1, "b": 1, "H": 2, "h": 2, "I": 4}[P.SIP_TAIL[present][1]]
        extra = draw(st.binary(max_size=size - 1))
    return P.Sip(**core, **tail, extra=extra)


@given(sips())
def test_sip_round_trip(sip: P.Sip) -> None:
    frame = sip.encode()
    assert P.decode_packet(frame) == sip
    assert P.decode_packet(frame).encode() == frame


@st.composite
def configs(draw) -> P.Config:
    present = draw(st.integers(0, len(P.CONFIG_FIELDS)))
    text = st.text(st.characters(min_codepoint=1, max_codepoint=255), max_size=12)
    ranges = {"s": text, "B": u8, "b": st.integers(-128, 127), "H": u16, "h": s16,
              "I": st.integers(0, 2**32 - 1)}
    values = {name: draw(ranges[fmt]) for name, fmt in P.CONFIG_FIELDS[:present]}
    return P.Config(**values)


@given(configs())
def test_config_round_trip(config: P.Config) -> None:
    frame = config.encode()
    assert P.decode_packet(frame) == config


@given(st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1))
def test_encoder_packet_round_trip(left: int, right: int) -> None:
    packet = P.EncoderPacket(left, right)
    assert P.decode_packet(packet.encode()) == packet


@given(st.text(st.characters(min_codepoint=1, max_codepoint=255), max_size=40),
       st.text(st.characters(min_codepoint=1, max_codepoint=255), max_size=20),
       st.text(st.characters(min_codepoint=1, max_codepoint=255), max_size=20))
def test_sync2_reply_round_trip(name: str, rtype: str, subtype: str) -> None:
    packet = P.Sync2Reply(name, rtype, subtype)
    assert P.decode_packet(packet.encode()) == packet


s32 = st.integers(-(2**31), 2**31 - 1)


@given(st.builds(P.SimStat, st.integers(0, 2**32 - 1), u16, u16, u16, s32, s32, s32, s32,
                 st.lists(s32, max_size=6).map(tuple)))
def test_simstat_round_trip(packet: P.SimStat) -> None:
    assert P.decode_packet(packet.encode()) == packet


@given(st.integers(0, 255).filter(lambda i: i not in (0, 1, 2, 0x20, 0x32, 0x33, 0x62, 0x90)),
       st.binary(max_size=100))
def test_unknown_packet_keeps_raw_bytes(packet_id: int, data: bytes) -> None:
    packet = P.decode_packet(P.Unknown(packet_id, data).encode())
    assert packet == P.Unknown(packet_id, data)


@given(st.binary(max_size=2000))
@settings(max_examples=300)
def test_decoder_never_raises(data: bytes) -> None:
    for source in ("robot", "client"):
        decoder = P.Decoder(source)
        decoder.feed(data)
        assert decoder.stats.skipped_bytes + decoder.pending <= len(data)


@given(st.lists(st.tuples(st.binary(max_size=30), sips()), min_size=1, max_size=8),
       st.binary(max_size=30))
@settings(max_examples=150)
def test_frames_in_random_bytes_are_all_found(chunks, tail_junk) -> None:
    stream = b""
    sent = []
    for junk, sip in chunks:
        stream += junk + sip.encode()
        sent.append(sip)
    stream += tail_junk
    decoder = P.Decoder()
    got = [p for p in decoder.feed(stream) + decoder.flush() if isinstance(p, P.Sip)]
    # Junk may by chance hold a valid frame too; every real SIP is found, in order.
    it = iter(got)
    assert all(any(g == s for g in it) for s in sent)


@given(st.binary(max_size=600), st.lists(st.integers(1, 40), max_size=60))
@settings(max_examples=200)
def test_chunking_does_not_change_the_packets(data: bytes, cuts: list[int]) -> None:
    # Mix in real frames so that something is found.
    stream = data[: len(data) // 2] + VECTORS["SIP_0x32_mobilesim_style"] + data[len(data) // 2 :]
    whole = P.Decoder()
    expected = whole.feed(stream)
    pieces = P.Decoder()
    got = []
    pos = 0
    for cut in cuts:
        got += pieces.feed(stream[pos : pos + cut])
        pos += cut
    got += pieces.feed(stream[pos:])
    assert got == expected
    assert pieces.stats == whole.stats
    one = P.Decoder()
    assert [p for b in stream for p in one.feed(bytes([b]))] == expected


def test_false_header_does_not_hide_a_frame() -> None:
    frame = VECTORS["SIP_0x32_minimal_core"]
    decoder = P.Decoder()
    assert decoder.feed(b"\xfa" + frame) == [P.decode_packet(frame)]
    assert decoder.skipped_bytes == 1
    # A false header whose count swallows the real frame costs only its first byte.
    decoder = P.Decoder()
    assert decoder.feed(b"\xfa\xfb\x10" + frame + bytes(20)) == [P.decode_packet(frame)]
    assert decoder.bad_checksums == 1


def test_flush_releases_frames_behind_an_unfinished_false_header() -> None:
    frame = VECTORS["SIP_0x32_minimal_core"]
    decoder = P.Decoder()
    assert decoder.feed(b"\xfa\xfb" + frame) == []  # count 0xfa: waits for 250 more bytes
    assert decoder.flush() == [P.decode_packet(frame)]
    assert decoder.stats.truncated == 1
    assert decoder.pending == 0


def test_decoder_counts_what_it_throws_away() -> None:
    frame = VECTORS["VEL_300"]
    bad = bytearray(frame)
    bad[-1] ^= 0xFF
    decoder = P.Decoder("client")
    out = decoder.feed(b"WMS2\r" + bytes(bad) + b"\xfa\xfb\x01" + frame)
    assert out == [P.Vel(300)]
    assert decoder.bad_checksums == 1
    assert decoder.bad_lengths == 1
    assert decoder.skipped_bytes == 5 + len(bad) + 3
    assert decoder.stats.frames == 1


def test_malformed_but_valid_checksum_frame_is_kept_as_unknown() -> None:
    body = bytes([0x32]) + bytes(18) + bytes([3])
    decoder = P.Decoder()
    assert decoder.feed(P.make_frame(body)) == [P.Unknown(0x32, body[1:])]
    assert decoder.stats.malformed == 1


def test_packet_fields_are_json_ready() -> None:
    sip = P.decode_packet(VECTORS["SIP_0x33_moving_2sonar_short"])
    fields = P.packet_fields(sip)
    json.dumps(fields)
    assert fields["sonar"] == [[3, 1500], [4, 5000]]
    assert P.packet_name(sip) == "SIP"
    assert P.packet_name(P.Vel(1)) == "VEL"
    assert P.packet_name(P.EStop()) == "E_STOP"


@given(st.lists(sips(), min_size=1, max_size=6))
@settings(max_examples=150)
def test_fast_path_gives_the_same_sips_as_the_general_one(batch: list[P.Sip]) -> None:
    stream = b"".join(s.encode() for s in batch)
    first = P.Decoder().feed(stream)  # learns the shapes (general path)
    again = P.Decoder().feed(stream)  # known shapes: the fast path
    assert first == again == [P.decode_packet(s.encode()) for s in batch] == batch
    assert all(type(s) is P.Sip for s in again)
