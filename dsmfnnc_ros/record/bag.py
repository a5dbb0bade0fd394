"""
Writing and reading the rosbag2 bags of ``dsmfnnc-record`` (MCAP storage), ROS-free.

The writer is rosbags' rosbag2 ``Writer`` with MCAP storage: ``metadata.yaml`` with the offered QoS of every topic,
one MCAP file whose schemas are the ROS 2 Jazzy message definitions (``ros2msg``) and whose messages are the
serialised CDR as it came off the wire.  rosbags closes an MCAP chunk only every 1 MiB; ``BagWriter`` also closes
one (and flushes the file) every ``chunk_period_s``, so a recorder killed without warning loses at most that much.
Such a bag has no ``metadata.yaml`` and no MCAP summary: ``read_messages`` then scans the MCAP file's records in
order (``ros2 bag reindex DIR`` restores the metadata for the ROS tools).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import time
from typing import Iterator

#: the longest a written message waits in memory for its MCAP chunk to reach the file, s
DEFAULT_CHUNK_PERIOD_S = 0.5


class BagError(Exception):
    """A bag cannot be written or read; the message is the one-line reason."""


def _typestore():
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


def qos_from_rmw(profiles) -> list:
    """
    Turn rclpy ``QoSProfile`` objects (a publisher's offered QoS) into rosbags ``Qos`` for the metadata.

    The enum values are rmw's in both; durations are split into (sec, nsec).
    """
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def t(d) -> QosTime:
        ns = int(d.nanoseconds)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)
    return [Qos(QosHistory(int(p.history)), int(p.depth), QosReliability(int(p.reliability)),
                QosDurability(int(p.durability)), t(p.deadline), t(p.lifespan), QosLiveliness(int(p.liveliness)),
                t(p.liveliness_lease_duration), bool(p.avoid_ros_namespace_conventions)) for p in profiles]


class BagWriter:
    """
    A rosbag2 bag with MCAP storage at ``path`` (a directory that must not exist yet).

    ``add_topic(topic, msgtype, qos)`` once per topic (``msgtype`` as ``pkg/msg/Type``; its definition from the
    Jazzy type store, or ``msgdef`` given), then ``write(topic, t_ns, cdr_bytes, publish_ns)``; ``close()`` writes
    the last chunk and ``metadata.yaml``. Raises ``BagError`` with a one-line reason on a path that cannot be
    created, an unknown message type and a failed write (a full disk).
    """

    def __init__(self, path, chunk_period_s: float = DEFAULT_CHUNK_PERIOD_S):
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        self.path = Path(path)
        if chunk_period_s <= 0.0:
            raise BagError(f'chunk_period_s must be > 0, got {chunk_period_s}')
        self.chunk_period_s = float(chunk_period_s)
        self._typestore = _typestore()
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
            self._writer.open()
        except WriterError as exc:
            raise BagError(str(exc)) from None
        except OSError as exc:
            raise BagError(f'cannot create the bag {self.path}: {exc.strerror or exc}') from None
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self._last_flush = time.monotonic()
        self.closed = False
        self._two_times_known = self._two_times()

    def knows_type(self, msgtype: str) -> bool:
        return msgtype in self._typestore.fielddefs

    def add_topic(self, topic: str, msgtype: str, qos=(), msgdef: str | None = None) -> None:
        if topic in self._connections:
            return
        if msgdef is None and not self.knows_type(msgtype):
            raise BagError(f'topic {topic}: message type {msgtype} is not a ROS 2 Jazzy type this recorder knows')
        try:
            if msgdef is None:
                conn = self._writer.add_connection(topic, msgtype, typestore=self._typestore,
                                                   offered_qos_profiles=list(qos))
            else:
                conn = self._writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01='',
                                                   offered_qos_profiles=list(qos))
        except OSError as exc:
            raise BagError(f'writing {self.path}: {exc.strerror or exc}') from None
        self._connections[topic] = conn
        self.counts[topic] = 0

    def write(self, topic: str, t_ns: int, data: bytes, publish_ns: int | None = None) -> None:
        """
        Write one message: ``t_ns`` its log (receive) time, ``publish_ns`` its publish (send) time, ns.

        MCAP keeps both, as rosbag2 does (``publish_ns`` None: the log time); rosbags' writer takes one time, so a
        message whose times differ is written here as its MCAP storage would write it, with both.
        """
        conn = self._connections[topic]
        t_ns = int(t_ns)
        publish_ns = t_ns if publish_ns is None else int(publish_ns)
        try:
            if publish_ns == t_ns or not self._two_times_known:
                self._writer.write(conn, t_ns, data)
            else:
                self._write_two_times(conn, t_ns, publish_ns, data)
            self.counts[topic] += 1
            if time.monotonic() - self._last_flush >= self.chunk_period_s:
                self.flush()
        except OSError as exc:
            raise BagError(f'writing {self.path}: {exc.strerror or exc}') from None

    def _two_times(self) -> bool:
        """Whether the MCAP storage is the one ``_write_two_times`` knows (rosbags 0.10/0.11, uncompressed)."""
        storage = self._writer.storage
        chunk = getattr(storage, 'chunk', None)
        return (hasattr(chunk, 'msgs') and hasattr(chunk, 'bio') and hasattr(storage, 'channel_stats')
                and hasattr(storage, 'close_chunk') and hasattr(self._writer, 'counts')
                and getattr(self._writer.compression_mode, 'name', '') == 'NONE')

    def _write_two_times(self, conn, log_ns: int, publish_ns: int, data: bytes) -> None:
        """Write as rosbags' ``McapWriter.write`` + ``Writer.write`` do, with the publish time the record holds."""
        writer, storage = self._writer, self._writer.storage
        storage.message_start_time = min(log_ns, storage.message_start_time)
        storage.message_end_time = max(log_ns, storage.message_end_time)
        storage.channel_stats[conn.id] += 1
        chunk = storage.chunk
        chunk.message_start_time = min(log_ns, chunk.message_start_time)
        chunk.message_end_time = max(log_ns, chunk.message_end_time)
        chunk.msgs[conn.id].append((log_ns, chunk.bio.tell()))
        body = (conn.id.to_bytes(2, 'little') + (0).to_bytes(4, 'little') + log_ns.to_bytes(8, 'little')
                + publish_ns.to_bytes(8, 'little') + bytes(data))          # channel, sequence, log, publish, data
        chunk.bio.write(b'\x05' + len(body).to_bytes(8, 'little') + body)   # op 0x05: Message
        if chunk.bio.tell() > 2**20:
            storage.close_chunk()
        writer.counts[conn.id] += 1
        writer.min_timestamp = min(log_ns, writer.min_timestamp)
        writer.max_timestamp = max(log_ns, writer.max_timestamp)

    def flush(self) -> None:
        """Close the pending MCAP chunk and hand the file's buffer to the OS (what a SIGKILL cannot take back)."""
        storage = self._writer.storage
        if storage is not None and storage.chunk.bio.tell():
            storage.close_chunk()
        if storage is not None:
            storage.bio.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.close()
        except OSError as exc:
            raise BagError(f'closing {self.path}: {exc.strerror or exc}') from None


@dataclass(frozen=True)
class BagMessage:
    topic: str
    msgtype: str
    log_time_ns: int            # when the recorder received it (DDS receive time)
    data: bytes                 # CDR as recorded
    message: object = None      # decoded by mcap_ros2 from the bag's own schema (``read_messages(decode=True)``)
    publish_time_ns: int = 0    # when its publisher sent it (DDS source time; a bag without it: the log time)


def mcap_files(path) -> list[Path]:
    p = Path(path)
    if p.is_file():
        return [p]
    files = sorted(p.glob('*.mcap'))
    if not files:
        raise BagError(f'{p}: no MCAP file (not a bag of dsmfnnc-record?)')
    return files


def read_messages(path, topics=None, decode: bool = False, progress=None, on_torn=None,
                  decode_topics=None) -> Iterator[BagMessage]:
    """
    Yield the recorded messages of a bag (directory or .mcap file) in file order, with the ``mcap`` library.

    Works on a complete bag and on one whose recorder was killed or ran out of disk: records are scanned in order,
    and a torn last record ends the scan (``on_torn(file, offset, reason)`` is told).  With ``decode`` each message
    is also decoded by ``mcap_ros2`` from the schema recorded in the bag (attributes as the ROS message's fields);
    with ``decode_topics`` only the messages of those topics are.  ``progress(file, bytes_read, bytes_total)`` is
    called every 5 % (at least 4 MiB) read.  Raises ``BagError`` on a file that is not MCAP.
    """
    import struct
    from mcap.exceptions import InvalidMagic, McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    wanted = None if topics is None else set(topics)
    factory = None
    decode_only = None if decode_topics is None else set(decode_topics)
    if decode or decode_only is not None:
        from mcap_ros2.decoder import DecoderFactory
        factory = DecoderFactory()
    for f in mcap_files(path):
        schemas: dict[int, object] = {}
        channels: dict[int, tuple[str, object]] = {}
        decoders: dict[int, object] = {}
        size = f.stat().st_size
        report_every = max(4 << 20, size // 20)
        next_report = report_every
        records = 0
        with open(f, 'rb') as stream:
            reader = StreamReader(stream, skip_magic=False, emit_chunks=False).records
            while True:
                try:
                    rec = next(reader, None)
                except (InvalidMagic, McapError, struct.error, ValueError, KeyError) as exc:
                    if records == 0 or isinstance(exc, InvalidMagic):
                        raise BagError(f'{f}: not a readable MCAP file ({type(exc).__name__}: {exc})') from None
                    if on_torn is not None:          # a recorder killed, or out of disk: the rest is complete
                        on_torn(f, stream.tell(), f'{type(exc).__name__}: {exc}')
                    break
                if rec is None:
                    break
                records += 1
                if progress is not None and stream.tell() >= next_report:
                    progress(f, stream.tell(), size)
                    next_report = stream.tell() + report_every
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas.get(rec.schema_id))
                elif isinstance(rec, Message):
                    topic, schema = channels.get(rec.channel_id, (None, None))
                    if topic is None:
                        raise BagError(f'{f}: message on channel {rec.channel_id}, which the file never defines')
                    if wanted is None or topic in wanted:
                        msg = None
                        if factory is not None and (decode_only is None or topic in decode_only):
                            dec = decoders.get(rec.channel_id)
                            if dec is None:
                                dec = decoders[rec.channel_id] = factory.decoder_for('cdr', schema)
                            msg = dec(rec.data)
                        yield BagMessage(topic, schema.name if schema else '', rec.log_time, bytes(rec.data), msg,
                                         rec.publish_time or rec.log_time)
