"""Writer -> reader round trips, and our bags read by the independent mcap_ros2 decoder."""

from __future__ import annotations

import os

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message, serialize_message

from orstereo_ros.bag.cdr import serialize
from orstereo_ros.bag.metadata import BagMetadata
from orstereo_ros.bag.msgdefs import full_definition_text
from orstereo_ros.bag.qos import SENSOR_DATA, parse_profiles
from orstereo_ros.bag.reader import BagReader, read_custom_data
from orstereo_ros.bag.writer import BagWriter, is_temporary
from orstereo_ros.errors import BagError
from orstereo_ros.stamps import stamp_ns


@pytest.mark.parametrize('compression', ['none', 'zstd', 'lz4'])
def test_stereo_messages_round_trip_byte_identical(tmp_path, stereo_messages, compression):
    out = tmp_path / 'bag.mcap'
    with BagWriter(out, compression=compression, chunk_size=2000) as writer:
        for topic, msg in stereo_messages:
            writer.write(topic, msg)
    with BagReader(out) as reader:
        got = list(reader.messages())
    assert len(got) == len(stereo_messages) == 18
    # Equal stamps keep write order (stable merge), so the sequences line up one to one.
    for (topic, msg), item in zip(stereo_messages, got, strict=True):
        assert item.topic == topic
        assert type(item.msg) is type(msg)
        # Our payloads are canonical CDR: re-serialising the decoded message gives the same
        # bytes, and rclpy decodes them to what it decodes from its own serialisation.
        assert serialize(item.msg, item.type) == serialize(msg, item.type) == item.data
        assert item.msg == deserialize_message(serialize_message(msg), type(msg))
        assert item.log_time_ns == item.publish_time_ns == stamp_ns(msg)


def test_writer_uses_rosbag2_schema_and_channel_conventions(tmp_path, stereo_messages):
    out = tmp_path / 'bag.mcap'
    with BagWriter(out) as writer:
        writer.add_topic('/left/image_rect', 'sensor_msgs/msg/Image', SENSOR_DATA)
        for topic, msg in stereo_messages:
            writer.write(topic, msg)
    with open(out, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert sorted(schemas) == ['sensor_msgs/msg/CameraInfo', 'sensor_msgs/msg/Image',
                                   'sensor_msgs/msg/PointCloud2', 'stereo_msgs/msg/DisparityImage']
        assert all(s.encoding == 'ros2msg' for s in schemas.values())
        disp_text = schemas['stereo_msgs/msg/DisparityImage'].data.decode()
        assert disp_text == full_definition_text('stereo_msgs/msg/DisparityImage')
        assert [line for line in disp_text.splitlines() if line.startswith('MSG: ')] == [
            'MSG: sensor_msgs/Image', 'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time',
            'MSG: sensor_msgs/RegionOfInterest']
        channels = {c.topic: c for c in summary.channels.values()}
        assert all(c.message_encoding == 'cdr' for c in channels.values())
        left_qos = yaml.safe_load(channels['/left/image_rect'].metadata['offered_qos_profiles'])
        assert left_qos[0]['reliability'] == 'best_effort' and left_qos[0]['depth'] == 5
        assert left_qos[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
        assert channels['/disparity'].metadata['topic_type_hash'].startswith('RIHS01_')
        meta = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        assert len(meta) == 1
        embedded = yaml.safe_load(meta[0].metadata['serialized_metadata'])
        assert embedded['version'] == 9 and embedded['message_count'] == 18



def test_two_image_topics_share_one_image_schema_as_in_rosbag2(tmp_path, stereo_messages):
    """A topic copied with its source schema text and one written from a message: one
    sensor_msgs/msg/Image schema, read back with the plain mcap reader."""
    out = tmp_path / 'bag.mcap'
    image_text = full_definition_text('sensor_msgs/msg/Image')
    with BagWriter(out) as writer:
        writer.add_topic('/left/image_rect', 'sensor_msgs/msg/Image', SENSOR_DATA,
                         definition=image_text)  # as process_bag copies an input topic
        for topic, msg in stereo_messages:
            writer.write(topic, msg)
        writer.write('/depth', stereo_messages[0][1])
    with open(out, 'rb') as f:
        summary = make_reader(f).get_summary()
    images = [s for s in summary.schemas.values() if s.name == 'sensor_msgs/msg/Image']
    assert len(images) == 1
    assert images[0].data.decode() == image_text
    names = [s.name for s in summary.schemas.values()]
    assert len(names) == len(set(names)), names
    image_channels = {c.topic: c.schema_id for c in summary.channels.values()
                      if summary.schemas[c.schema_id].name == 'sensor_msgs/msg/Image'}
    assert image_channels == dict.fromkeys(['/left/image_rect', '/right/image_rect', '/depth'],
                                           images[0].id)

def test_independent_mcap_ros2_decoder_reads_our_bag(tmp_path, stereo_messages):
    out = tmp_path / 'bag.mcap'
    with BagWriter(out, compression='zstd') as writer:
        for topic, msg in stereo_messages:
            writer.write(topic, msg)
    with open(out, 'rb') as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()])
                       .iter_decoded_messages(log_time_order=True))
    assert len(decoded) == 18
    by_topic = {}
    for _schema, channel, _message, obj in decoded:
        by_topic.setdefault(channel.topic, []).append(obj)
    disp = by_topic['/disparity'][0]
    assert disp.f == pytest.approx(100.0) and disp.image.encoding == '32FC1'
    assert disp.image.data == stereo_messages[4][1].image.data.tobytes()
    cloud = by_topic['/points2'][2]
    assert [f.name for f in cloud.fields] == ['x', 'y', 'z', 'rgb'] and cloud.point_step == 16
    info = by_topic['/right/camera_info'][1]
    assert list(info.p)[3] == pytest.approx(-10.0)


def test_bag_folder_gets_a_version_9_metadata_yaml(tmp_path, stereo_messages):
    out = tmp_path / 'flight'
    with BagWriter(out) as writer:
        for topic, msg in stereo_messages:
            writer.write(topic, msg)
    assert sorted(p.name for p in out.iterdir()) == ['flight_0.mcap', 'metadata.yaml']
    raw = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert raw['version'] == 9 and raw['storage_identifier'] == 'mcap'
    assert raw['relative_file_paths'] == ['flight_0.mcap']
    assert raw['starting_time']['nanoseconds_since_epoch'] == 1_700_000_000_000_000_000
    assert raw['duration']['nanoseconds'] == 200_000_000
    topic = raw['topics_with_message_count'][0]
    assert isinstance(topic['topic_metadata']['offered_qos_profiles'], list)
    meta = BagMetadata.load(out / 'metadata.yaml')
    assert meta.message_count == 18
    assert {t.name: t.message_count for t in meta.topics}['/points2'] == 3
    with BagReader(out) as reader:
        assert reader.message_count == 18
        assert reader.time_range() == (1_700_000_000_000_000_000, 1_700_000_000_200_000_000)


def test_reader_filters_by_topic_and_half_open_time_range(tmp_path, stereo_messages):
    out = tmp_path / 'bag.mcap'
    with BagWriter(out, chunk_size=1500) as writer:
        for topic, msg in stereo_messages:
            writer.write(topic, msg)
    t0 = 1_700_000_000_000_000_000
    with BagReader(out) as reader:
        got = list(reader.messages('left/image_rect', start_ns=t0 + 100_000_000,
                                   stop_ns=t0 + 200_000_000))
        assert [(m.topic, m.log_time_ns) for m in got] == [('/left/image_rect',
                                                            t0 + 100_000_000)]
        assert [m.msg for m in reader.messages(['/points2'], decode=False)] == [None] * 3


def test_reader_merges_out_of_order_writes_into_log_time_order(tmp_path):
    from .messages import make_image

    out = tmp_path / 'bag.mcap'
    stamps = [5, 1, 4, 2, 3]
    with BagWriter(out, chunk_size=200) as writer:  # one message per chunk
        for s in stamps:
            writer.write('/img', make_image(s * 1000))
    with BagReader(out) as reader:
        assert [m.log_time_ns for m in reader.messages()] == [1000, 2000, 3000, 4000, 5000]


def test_reader_raises_on_unknown_topic_naming_the_available_ones(tmp_path, stereo_messages):
    out = tmp_path / 'bag.mcap'
    with BagWriter(out) as writer:
        writer.write(*stereo_messages[0])
    with BagReader(out) as reader, pytest.raises(BagError, match=r"'/nope' is not in bag .*"
                                                 r"\['/left/image_rect'\]"):
        list(reader.messages('/nope'))


def test_writer_refuses_to_overwrite_an_existing_path(tmp_path):
    (tmp_path / 'x.mcap').write_bytes(b'keep me')
    with pytest.raises(BagError, match='refusing to overwrite .*x.mcap'):
        BagWriter(tmp_path / 'x.mcap')
    assert (tmp_path / 'x.mcap').read_bytes() == b'keep me'


def test_writer_closes_a_valid_bag_when_the_block_raises(tmp_path, stereo_messages):
    out = tmp_path / 'crash.mcap'
    with pytest.raises(RuntimeError, match='engine died'), BagWriter(out) as writer:
        for topic, msg in stereo_messages[:4]:
            writer.write(topic, msg)
        raise RuntimeError('engine died')
    with open(out, 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == 4
    with BagReader(out) as reader:
        assert len(list(reader.messages())) == 4


@pytest.mark.parametrize('name', ['flight', 'flight.mcap'])
def test_writer_writes_under_a_temporary_name_and_renames_when_finished(tmp_path,
                                                                       stereo_messages, name):
    out = tmp_path / name
    with BagWriter(out, custom_data={'orstereo_ros.output': 'test'}) as writer:
        for topic, msg in stereo_messages:
            writer.write(topic, msg)
        assert not out.exists()
        (temporary,) = tmp_path.iterdir()
        assert is_temporary(temporary) and temporary == writer.temporary_path
        assert temporary.name.startswith(f'{name}.incomplete-{os.getpid()}-')
        writer.custom_data['orstereo_ros.status'] = 'complete'
    assert list(tmp_path.iterdir()) == [out]
    assert read_custom_data(out) == {'orstereo_ros.output': 'test',
                                     'orstereo_ros.status': 'complete'}
    with BagReader(out) as reader:
        assert reader.message_count == 18


def test_writer_refuses_to_rename_onto_a_path_that_appeared_meanwhile(tmp_path,
                                                                      stereo_messages):
    out = tmp_path / 'late.mcap'
    writer = BagWriter(out)
    writer.write(*stereo_messages[0])
    out.write_bytes(b'someone else')
    with pytest.raises(BagError, match=r'cannot write bag .*late.mcap: .*late.mcap appeared '
                                       r'while the bag was written.*the unfinished output was '
                                       r'removed'):
        writer.close()
    assert list(tmp_path.iterdir()) == [out] and out.read_bytes() == b'someone else'


def test_writer_rejects_a_type_change_on_a_registered_topic(tmp_path, stereo_messages):
    with BagWriter(tmp_path / 'b.mcap') as writer:
        writer.write(*stereo_messages[0])
        with pytest.raises(BagError, match='already registered with type sensor_msgs/msg/Image'):
            writer.write('/left/image_rect', stereo_messages[1][1])


def test_qos_parser_reads_int_and_named_enums_and_legacy_infinity():
    old = ('- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n'
           '    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\n    sec: 10\n    nsec: 0\n'
           '  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n'
           '  avoid_ros_namespace_conventions: false')
    (p,) = parse_profiles(old)
    assert (p.history, p.reliability, p.durability, p.liveliness) == (
        'unknown', 'reliable', 'volatile', 'automatic')
    assert p.deadline_ns == 9223372036854775807 and p.lifespan_ns == 10_000_000_000
    assert p.liveliness_lease_duration_ns == 0
    assert parse_profiles([SENSOR_DATA.to_dict()]) == [SENSOR_DATA]
    assert parse_profiles('') == []
    with pytest.raises(BagError, match="unknown enum name 'sometimes'"):
        parse_profiles([{'reliability': 'sometimes'}])


def test_a_keyboard_interrupt_before_the_close_holds_signals_still_finishes_the_bag(
        tmp_path, monkeypatch):
    """A raising handler can cut in between a `with` block's end and close()'s hold: the bag
    is finished all the same, then the KeyboardInterrupt goes on."""
    import orstereo_ros.bag.writer as writer_module

    real_held = writer_module.held
    calls = []

    def held_cut_once():
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt('SIGTERM')  # the signal lands before the hold
        return real_held()

    monkeypatch.setattr(writer_module, 'held', held_cut_once)
    out = tmp_path / 'bag'
    with pytest.raises(KeyboardInterrupt, match='SIGTERM'), BagWriter(out) as writer:
        writer.add_topic('/t', 'std_msgs/msg/String')
        writer.write_serialized('/t', b'\x00\x01\x00\x00\x02\x00\x00\x00a\x00', 1)
    assert len(calls) == 2
    meta = BagMetadata.load(out / 'metadata.yaml')
    assert meta.message_count == 1
    with BagReader(out) as reader:
        assert reader.damage == []
        assert sum(1 for _ in reader.messages(decode=False)) == 1
