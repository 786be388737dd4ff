"""Damaged bags, by class: corruption inside a chunk, broken record framing, truncation at several
offsets, broken footer / summary / metadata.yaml, empty and foreign files, other MCAP profiles.

Each case checks that the reader names the damage for what it is (corrupt vs truncated), keeps every
intact chunk (also those after a damaged one), counts what it lost against an independent reader's view
of the intact file (the mcap library's summary), and that `recover` gives a bag rosbags reads completely.
The CLI readers (record --info, resim, plot) exit 3 with a warning on a damaged bag. No DDS here except
the replay case."""

from __future__ import annotations

import shutil
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from ehss_record.bag import BagError, BagReader, BagWriter, bag_custom_data, check_bag, read_metadata, recover
from ehss_record.scan import MAGIC
from rosutil import ROOT

PS, VC, REF = '/ehss/plant_state', '/ehss/valve_command', '/ehss/reference'
N_STEPS = 900
CHUNK = 32 * 1024


def _write(path: Path, n: int = N_STEPS) -> None:
    """A bag of n steps (plant_state, valve_command, reference per step, 1 ms apart) in ~9 chunks of
    ~13 KiB compressed (random values: compression keeps chunks larger than the 4 KiB damage)."""
    from ehss_msgs.msg import PlantState, Reference, ValveCommand

    rng = np.random.default_rng(1)

    topics = {PS: ('ehss_msgs/msg/PlantState', None), VC: ('ehss_msgs/msg/ValveCommand', None),
              REF: ('ehss_msgs/msg/Reference', None)}
    with BagWriter(path, topics, chunk_size=CHUNK, custom_data={'note': 'damage test'}) as bag:
        for k in range(n):
            t = 1_000_000_000 + k * 1_000_000
            x = rng.normal(size=8)
            bag.write(PS, PlantState(step=k, time=k * 1e-3, position=x[0], velocity=x[1], load_pressure=x[2],
                                     true_position=x[3], true_velocity=x[4], true_load_pressure=x[5],
                                     current=x[6]), t)
            bag.write(REF, Reference(step=k, r=0.2 + 1e-3 * x[7], r_dot=x[7]), t + 1)
            bag.write(VC, ValveCommand(step=k, current=1e-3 * x[0]), t + 2)


@pytest.fixture(scope='module')
def intact(tmp_path_factory) -> tuple[Path, list]:
    """The intact bag and its chunks as the mcap library's summary lists them (offset, length, messages)."""
    from mcap.reader import make_reader

    bag = tmp_path_factory.mktemp('damage') / 'intact'
    _write(bag)
    log_times = [m.log_time for m in BagReader(bag).messages()]
    with open(bag / 'intact_0.mcap', 'rb') as fh:
        summary = make_reader(fh).get_summary()
    chunks = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        n = sum(ci.message_start_time <= t <= ci.message_end_time for t in log_times)
        chunks.append((ci.chunk_start_offset, ci.chunk_length, n, ci.message_start_time, ci.message_end_time))
    assert 8 <= len(chunks) <= 12 and sum(c[2] for c in chunks) == 3 * N_STEPS
    assert min(c[1] for c in chunks[:-1]) > 4096 + 512
    return bag, chunks


def _copy(intact_bag: Path, tmp_path: Path, name: str = 'b') -> tuple[Path, Path]:
    dst = tmp_path / name
    shutil.copytree(intact_bag, dst)
    f = dst / 'intact_0.mcap'
    return dst, f


def _overwrite(f: Path, offset: int, data: bytes) -> None:
    with open(f, 'r+b') as fh:
        fh.seek(offset)
        fh.write(data)


def _steps(bag: Path) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for raw, msg in BagReader(bag).decoded():
        out.setdefault(raw.topic, []).append(msg.step)
    return out


def _rosbags_steps(bag: Path) -> list[int]:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        return [reader.deserialize(raw, c.msgtype).step for c, _t, raw in reader.messages() if c.topic == VC]


def _steps_without(chunks: list, lost: set[int]) -> list[int]:
    """valve_command steps of the intact bag outside the lost chunks (by log-time range)."""
    keep = []
    for k in range(N_STEPS):
        t = 1_000_000_000 + k * 1_000_000 + 2
        if not any(chunks[i][3] <= t <= chunks[i][4] for i in lost):
            keep.append(k)
    return keep


@pytest.mark.parametrize('which', [0, 4, -1])
def test_4k_corrupt_region_inside_a_chunk_is_corruption_and_recovery_keeps_the_rest(
        intact, tmp_path: Path, which: int) -> None:
    bag0, chunks = intact
    bag, f = _copy(bag0, tmp_path)
    off, length, n_lost, _t0, _t1 = chunks[which]
    rng = np.random.default_rng(5)
    _overwrite(f, off + length // 2 - 2048, rng.bytes(4096))
    rep = check_bag(bag)
    assert rep.corrupt and not rep.truncated and rep.damaged
    [d] = [d for fr in rep.files for d in fr.damages]
    assert d.kind == 'corrupt' and d.chunks == 1 and d.messages == n_lost and d.offset == off
    assert 'CRC' in d.reason or 'decompression' in d.reason
    assert rep.lost_messages == n_lost and rep.messages == 3 * N_STEPS - n_lost
    assert 'corrupt' in rep.warning() and 'truncated' not in rep.warning()
    idx = which % len(chunks)
    want = _steps_without(chunks, {idx})
    assert _steps(bag)[VC] == want  # every chunk after the damaged one is read
    meta, old = recover(bag)
    assert old.lost_messages == n_lost and meta['message_count'] == 3 * N_STEPS - n_lost
    assert _rosbags_steps(bag) == want and not check_bag(bag).damaged


def test_broken_chunk_framing_resynchronises_on_the_next_chunk(intact, tmp_path: Path) -> None:
    bag0, chunks = intact
    bag, f = _copy(bag0, tmp_path)
    off, _length, n_lost, _t0, _t1 = chunks[3]
    _overwrite(f, off + 1, struct.pack('<Q', 123456789))  # the chunk's record length
    rep = check_bag(bag)
    assert rep.corrupt and not rep.truncated
    assert rep.files[0].summary_ok and rep.lost_messages == n_lost  # counted from the summary statistics
    assert _steps(bag)[VC] == _steps_without(chunks, {3})
    _overwrite(f, off, b'\xee')  # the opcode as well
    assert check_bag(bag).lost_messages == n_lost
    meta, _ = recover(bag)
    assert meta['message_count'] == 3 * N_STEPS - n_lost


@pytest.mark.parametrize('fraction', [0.1, 0.33, 0.6, 0.99])
def test_truncation_is_named_truncation_and_counted(intact, tmp_path: Path, fraction: float) -> None:
    bag0, chunks = intact
    bag, f = _copy(bag0, tmp_path)
    data = f.read_bytes()
    cut = int(len(data) * fraction)
    f.write_bytes(data[:cut])
    rep = check_bag(bag)
    complete = [i for i, c in enumerate(chunks) if c[0] + c[1] <= cut]
    kept = sum(chunks[i][2] for i in complete)
    assert rep.messages == kept and not rep.corrupt
    if kept == 3 * N_STEPS:  # cut inside the summary: nothing lost, said in a note
        assert not rep.damaged and any('summary or footer' in n for n in rep.notes())
    else:
        assert rep.damaged and rep.truncated and 'truncated' in rep.warning()
        assert rep.lost_messages == 3 * N_STEPS - kept  # from the metadata.yaml of the finished bag
        assert f'{3 * N_STEPS - kept} messages lost' in rep.warning()
    meta, _ = recover(bag)
    assert meta['message_count'] == kept
    assert _rosbags_steps(bag) == _steps_without(chunks, set(range(len(chunks))) - set(complete))


def test_cut_at_a_record_boundary_is_caught_by_the_metadata_counts(intact, tmp_path: Path) -> None:
    bag0, chunks = intact
    bag, f = _copy(bag0, tmp_path)
    data = f.read_bytes()
    f.write_bytes(data[:chunks[5][0]])  # ends exactly before chunk 5: every record complete
    rep = check_bag(bag)
    kept = sum(c[2] for c in chunks[:5])
    assert rep.unfinished and not rep.files[0].damages and rep.messages == kept
    assert rep.damaged and rep.lost_messages == 3 * N_STEPS - kept
    assert 'metadata.yaml lists' in rep.warning()


def test_unfinished_bag_with_its_first_chunk_corrupt_rebuilds_the_channels(intact, tmp_path: Path) -> None:
    """A killed recorder leaves no summary; if the chunk holding the channel records is damaged, the
    channels come back from metadata.yaml and the later chunks are kept."""
    bag0, chunks = intact
    bag, f = _copy(bag0, tmp_path)
    last_off, last_len = chunks[-1][0], chunks[-1][1]
    data = f.read_bytes()
    f.write_bytes(data[:last_off + last_len])  # the message indexes, data end and summary are gone
    _overwrite(f, chunks[0][0] + 200, b'\x00' * 64)
    rep = check_bag(bag)
    assert rep.corrupt and rep.unfinished and not rep.files[0].summary_ok
    assert rep.files[0].unknown_channel_messages == 0
    assert any('rebuilt from the bag metadata' in n for n in rep.notes())
    assert _steps(bag)[VC] == _steps_without(chunks, {0})
    meta, _ = recover(bag)
    assert _rosbags_steps(bag) == _steps_without(chunks, {0})
    assert meta['custom_data']['note'] == 'damage test'


def test_footer_summary_and_trailing_magic_damage_lose_nothing(intact, tmp_path: Path) -> None:
    bag0, _chunks = intact
    size = (bag0 / 'intact_0.mcap').stat().st_size
    for name, offset, junk, note in [('footer', size - 8 - 29 + 1, b'\xff' * 8, 'footer is damaged'),
                                     ('crc', size - 8 - 4, b'\x01\x02\x03\x04', 'summary CRC mismatch'),
                                     ('magic', size - 8, b'XXXXXXXX', '')]:
        bag, f = _copy(bag0, tmp_path, name)
        _overwrite(f, offset, junk)
        rep = check_bag(bag)
        assert rep.messages == 3 * N_STEPS and not rep.damaged, name
        assert not note or any(note in n for n in rep.notes()), (name, rep.notes())
        assert len(_steps(bag)[VC]) == N_STEPS
        meta, _ = recover(bag)
        assert meta['message_count'] == 3 * N_STEPS and len(_rosbags_steps(bag)) == N_STEPS


@pytest.mark.parametrize('content', [b'\x00\xff garbage {[', b'just a string\n',
                                     b'rosbag2_bagfile_information: 3\n', None])
def test_damaged_or_missing_metadata_yaml(intact, tmp_path: Path, content: bytes | None) -> None:
    bag0, _chunks = intact
    bag, _f = _copy(bag0, tmp_path)
    if content is None:
        (bag / 'metadata.yaml').unlink()
    else:
        (bag / 'metadata.yaml').write_bytes(content)
    with pytest.raises(BagError, match='metadata'):
        read_metadata(bag)
    reader = BagReader(bag)
    assert sum(1 for _ in reader.messages()) == 3 * N_STEPS and not reader.report.damaged
    assert any('metadata.yaml' in n for n in reader.report.notes())
    # custom_data (the plant parameters resim needs) from the copy inside the MCAP file
    assert bag_custom_data(bag)['note'] == 'damage test'
    meta, _ = recover(bag)
    assert meta['message_count'] == 3 * N_STEPS and meta['custom_data']['note'] == 'damage test'
    assert len(_rosbags_steps(bag)) == N_STEPS


def test_empty_foreign_and_stub_files(tmp_path: Path) -> None:
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(BagError, match='holds no .mcap file'):
        BagReader(tmp_path / 'empty_dir')
    with pytest.raises(BagError, match='no bag at'):
        BagReader(tmp_path / 'missing')
    cases = {'zero.mcap': (b'', 'empty \\(0 bytes\\)'),
             'text.mcap': (b'hello, not a bag\n', 'not an MCAP file'),
             'bad.mcap': (b'\x89MCAP1\r\n' + bytes(40), 'not an MCAP file')}
    for name, (data, match) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(BagError, match=match):
            check_bag(tmp_path / name)
    for stub in (MAGIC[:5], MAGIC + b'\x01\x20\x00'):  # cut inside the magic, inside the header record
        (tmp_path / 'stub.mcap').write_bytes(stub)
        rep = check_bag(tmp_path / 'stub.mcap')
        assert rep.truncated and rep.messages == 0 and 'truncated' in rep.warning()


def test_other_profiles_and_encodings(tmp_path: Path) -> None:
    from mcap.writer import Writer
    from rclpy.serialization import serialize_message

    from ehss_msgs.msg import ValveCommand
    from ehss_record.bag import CdrSizer, message_definition

    data = CdrSizer().trim('ehss_msgs/msg/ValveCommand', serialize_message(ValveCommand(step=3)))
    for profile, enc, ok in [('', 'cdr', True), ('x-custom', 'cdr', True), ('ros2', 'json', False)]:
        p = tmp_path / f'p_{profile or "none"}_{enc}.mcap'
        with open(p, 'wb') as fh:
            w = Writer(fh)
            w.start(profile=profile)
            sid = w.register_schema('ehss_msgs/msg/ValveCommand', 'ros2msg',
                                    message_definition('ehss_msgs/msg/ValveCommand').encode())
            cid = w.register_channel(VC, enc, sid)
            w.add_message(cid, 1, data if enc == 'cdr' else b'{}', 1)
            w.finish()
        if ok:
            r = BagReader(p)
            assert [m.step for _raw, m in r.decoded()] == [3]
            assert profile == 'ros2' or any('profile' in n for n in r.report.notes())
        else:
            with pytest.raises(BagError, match='not a ROS 2 channel'):
                check_bag(p)


def _cli(argv: list[str]) -> int:
    sys.path.insert(0, str(ROOT / 'tools'))
    from ehss_cli.main import main

    return main(argv)


def test_cli_readers_warn_and_exit_3_on_a_cut_bag(intact, tmp_path: Path, capsys) -> None:
    bag0, chunks = intact
    for cmd in (['record', '--info'], ['resim'], ['plot']):
        bag, f = _copy(bag0, tmp_path, cmd[0])
        assert _cli([*cmd, str(bag)]) in (0, 1), cmd  # intact: 0 (resim: 0, not exact is no error here)
        capsys.readouterr()
        data = f.read_bytes()
        f.write_bytes(data[:len(data) * 6 // 10])
        assert _cli([*cmd, str(bag)]) == 3, cmd
        err = capsys.readouterr().err
        assert 'WARNING' in err and 'truncated' in err and 'messages lost' in err, (cmd, err)
