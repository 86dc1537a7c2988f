"""MAVLink 2 signing of the deep-space uplink: keys, frames signed by pymavlink, our check."""

import os
import stat

import pytest

from protocols.mavlink import FrameParser, dialect, new_mav
from protocols.signing import KEY_BYTES, SigningError, load_key, new_key_file, sign_outgoing, signature_ok

d = dialect()
KEY = bytes(range(32))


def command_frame(mav, seq: int = 7) -> bytes:
    return bytes(d.MAVLink_sailplane_command_message(1, 0, seq, 0, 0, 31101, 2, 0, 0, 0, 0, 0, 0).pack(mav))


def test_signed_frames_verify_and_anything_else_does_not():
    tx = new_mav(255, 190)
    sign_outgoing(tx, KEY, link_id=3)
    frame = command_frame(tx)
    assert frame[2] & 0x01 and signature_ok(frame, KEY)
    assert not signature_ok(frame, bytes(32))  # another key
    tampered = bytearray(frame)
    tampered[14] ^= 0x01  # a payload bit
    assert not signature_ok(tampered, KEY)
    assert not signature_ok(command_frame(new_mav(255, 190)), KEY)  # unsigned
    assert not signature_ok(frame[:-1], KEY)  # truncated
    # received through a parser without the key, the message still holds the whole frame
    (msg,) = FrameParser(new_mav(1, 1)).feed_datagram(frame)
    assert signature_ok(msg.get_msgbuf(), KEY)
    # re-signing the same command gives a later timestamp and another valid signature
    again = command_frame(tx)
    assert again[-13:-6] != frame[-13:-6] and signature_ok(again, KEY)


def test_key_files(tmp_path):
    path = tmp_path / "key"
    key = new_key_file(path)
    assert len(key) == KEY_BYTES and load_key(path) == key
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    raw = tmp_path / "raw"
    raw.write_bytes(KEY)
    assert load_key(raw) == KEY
    (tmp_path / "short").write_text("abcd\n")
    with pytest.raises(SigningError, match="64 hex digits"):
        load_key(tmp_path / "short")
    with pytest.raises(SigningError, match="missing"):
        load_key(tmp_path / "missing")
    with pytest.raises(SigningError):
        sign_outgoing(new_mav(1, 1), b"short")


# -- per-vehicle keys: created on first use, 0600, reused ---------------------------------------

def test_the_default_key_is_created_on_first_use_with_0600_and_reused(tmp_path, monkeypatch):
    from protocols.signing import default_key_path, provision_key

    monkeypatch.setenv("SAILPLANE_KEY_DIR", str(tmp_path / "keys"))
    path, key, created = provision_key("sp1")
    assert created and path == tmp_path / "keys" / "sp1.key" == default_key_path("sp1")
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600 and stat.S_IMODE(os.stat(path.parent).st_mode) == 0o700
    assert len(key) == KEY_BYTES and load_key(path) == key
    again = provision_key("sp1")
    assert again == (path, key, False)  # the same key, not a new one
    other = provision_key("sp2")
    assert other[2] and other[1] != key  # one key per vehicle
    # an explicit file wins and is never created
    explicit = tmp_path / "mine.key"
    mine = new_key_file(explicit)
    assert provision_key("sp1", explicit) == (explicit, mine, False)
    with pytest.raises(SigningError):
        provision_key("sp1", tmp_path / "absent.key")
    # a key others can read is refused, naming the fix
    os.chmod(path, 0o644)
    with pytest.raises(SigningError, match="chmod 600"):
        provision_key("sp1")
    with pytest.raises(SigningError, match="vehicle id"):
        default_key_path("../evil")


def test_without_the_env_var_keys_go_under_xdg_config_home(tmp_path, monkeypatch):
    from protocols.signing import key_dir

    monkeypatch.delenv("SAILPLANE_KEY_DIR", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    assert key_dir() == tmp_path / "sailplane" / "keys"


def test_a_passphrase_key_is_mavproxys_sha256_of_the_passphrase(tmp_path):
    import hashlib

    (tmp_path / "k").write_text("passphrase correct-horse\n")
    assert load_key(tmp_path / "k") == hashlib.sha256(b"correct-horse").digest()


# -- the vehicle's acceptance: signature, then a per-stream window of timestamps ------------------

def _frames(mav, n):
    return [command_frame(mav, seq) for seq in range(n)]


def test_the_verifier_drops_unsigned_wrong_key_and_replayed_and_tolerates_reordering():
    from protocols.signing import REPLAY_WINDOW, UplinkVerifier, Verdict

    v = UplinkVerifier(KEY)
    tx = new_mav(255, 190)
    sign_outgoing(tx, KEY)
    a, b, c = _frames(tx, 3)
    assert v.check(command_frame(new_mav(255, 190))) is Verdict.UNSIGNED
    forger = new_mav(255, 190)
    sign_outgoing(forger, bytes(32))
    assert v.check(command_frame(forger)) is Verdict.BAD_SIGNATURE
    assert [v.check(f) for f in (a, c, b)] == [Verdict.OK] * 3  # b overtaken by c: still accepted
    assert [v.check(f) for f in (a, b, c)] == [Verdict.REPLAYED] * 3
    # another link id is another stream; a forged frame never moves a window
    other = new_mav(255, 190)
    sign_outgoing(other, KEY, link_id=1)
    assert v.check(command_frame(other)) is Verdict.OK
    # older than the window: dropped even if never seen
    late = _frames(tx, REPLAY_WINDOW + 2)
    assert v.check(late[-1]) is Verdict.OK and all(v.check(f) is Verdict.OK for f in late[1:-1])
    assert v.check(late[0]) is Verdict.REPLAYED  # REPLAY_WINDOW newer ones already in


def test_two_senders_on_one_stream_that_keep_to_the_wall_clock_are_both_accepted(monkeypatch):
    """Two station processes (same system, component, link id) each stamp at least the wall
    clock before a frame (refresh_timestamp): their interleaved frames pass the window. The
    clock ticks once a frame (10 µs: frames of two processes further apart than that); on the
    real clock a tight loop sends two frames inside one tick, which the window must take for
    a replay (2026-12-25: this test failed so on a fast run)."""
    import itertools

    from protocols import signing
    from protocols.signing import REPLAY_WINDOW, UplinkVerifier, Verdict, refresh_timestamp

    ticks = itertools.count(signing._wall_timestamp())
    monkeypatch.setattr(signing, "_wall_timestamp", lambda: next(ticks))

    v = UplinkVerifier(KEY)
    first, second = new_mav(255, 190), new_mav(255, 190)
    sign_outgoing(first, KEY)
    first.signing.timestamp -= 10_000_000  # started 100 s earlier and sent little since
    sign_outgoing(second, KEY)
    verdicts = []
    n = 3 * REPLAY_WINDOW  # more than the window: without the refresh the first's frames fall below it
    for i in range(n):
        mav = first if i % 2 else second
        refresh_timestamp(mav)
        verdicts.append(v.check(command_frame(mav, i)))
    assert verdicts == [Verdict.OK] * n


def test_the_window_floors_survive_a_restart_through_export_and_restore():
    from protocols.signing import UplinkVerifier, Verdict

    tx = new_mav(255, 190)
    sign_outgoing(tx, KEY)
    old, newer = _frames(tx, 2)
    before = UplinkVerifier(KEY)
    assert before.check(old) is Verdict.OK and before.check(newer) is Verdict.OK
    state = before.export_state()
    assert state == {"255:190:0": int.from_bytes(newer[-12:-6], "little")}
    after = UplinkVerifier(KEY)  # a new process
    after.restore_state(state)
    assert after.check(old) is Verdict.REPLAYED and after.check(newer) is Verdict.REPLAYED
    assert after.check(command_frame(tx)) is Verdict.OK  # the station's next frame
    assert after.export_state()["255:190:0"] > state["255:190:0"]
    with pytest.raises(ValueError):
        after.restore_state({"255:190": 1})
