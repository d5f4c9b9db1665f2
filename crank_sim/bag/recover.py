"""``crank_sim bag recover``: make a bag valid again after its writer was killed.

Every storage file without a readable summary (writer killed, disk full) is read
with ``mcap``'s ``NonSeekingReader`` up to the first incomplete record (all
complete chunks survive) and rewritten as a finished MCAP file with the same
schemas, channels (QoS, type hash), times and sequence numbers. The damaged
original is kept next to it as ``<file>.damaged`` unless ``keep_damaged=False``.
``metadata.yaml`` is then rebuilt from the files' summaries.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import NonSeekingReader

from crank_sim.bag.metadata import (
    FileMeta,
    TopicMeta,
    build_metadata,
    qos_from_yaml,
    read_metadata,
    write_metadata,
)
from crank_sim.bag.reader import bag_files, is_complete, read_summary
from crank_sim.bag.writer import BagError, BagWriter, StorageOptions

DAMAGED_SUFFIX = ".damaged"


@dataclass
class FileReport:
    path: str
    status: str  # "ok" (already complete) or "recovered"
    messages: int
    note: str = ""


@dataclass
class RecoverReport:
    path: str
    files: list[FileReport] = field(default_factory=list)
    message_count: int = 0

    @property
    def recovered(self) -> int:
        return sum(1 for f in self.files if f.status == "recovered")


def _rebuild_file(src: Path, known: dict[str, TopicMeta], keep_damaged: bool) -> FileReport:
    tmp = src.with_name(src.stem + ".recovering.mcap")
    if tmp.exists():
        tmp.unlink()
    writer = BagWriter(tmp, StorageOptions(flush_period=1e9))
    count = 0
    note = ""
    try:
        with open(src, "rb") as fh:
            reader = NonSeekingReader(fh, validate_crcs=True)
            try:
                for schema, channel, msg in reader.iter_messages(log_time_order=False):
                    if not writer.has_topic(channel.topic):
                        md = channel.metadata
                        writer.add_topic(
                            channel.topic,
                            schema.name if schema else "",
                            offered_qos_profiles=qos_from_yaml(md.get("offered_qos_profiles", "")),
                            type_hash=md.get("topic_type_hash", ""),
                            definition=schema.data.decode("utf-8") if schema else "",
                            serialization_format=channel.message_encoding,
                        )
                    writer.write(channel.topic, msg.data, msg.log_time, msg.publish_time,
                                 msg.sequence)
                    count += 1
            except Exception as exc:  # the truncated tail: any decode error ends the scan
                note = f"stopped at damaged tail: {type(exc).__name__}: {exc}"
        for name, meta in known.items():  # topics announced but without surviving messages
            if not writer.has_topic(name):
                writer.add_topic(name, meta.type, offered_qos_profiles=meta.offered_qos_profiles,
                                 type_hash=meta.type_description_hash)
        writer.close()
    except BaseException:
        writer.close()
        tmp.unlink(missing_ok=True)
        raise
    if keep_damaged:
        os.replace(src, src.with_name(src.name + DAMAGED_SUFFIX))
    os.replace(tmp, src)
    return FileReport(str(src), "recovered", count, note)


def _known_topics(info: dict[str, Any] | None) -> dict[str, TopicMeta]:
    out: dict[str, TopicMeta] = {}
    for entry in (info or {}).get("topics_with_message_count") or []:
        tm = entry.get("topic_metadata") or {}
        if "name" in tm and "type" in tm:
            qos = tm.get("offered_qos_profiles") or []
            out[tm["name"]] = TopicMeta(
                tm["name"], tm["type"],
                qos if isinstance(qos, list) else qos_from_yaml(str(qos)),
                tm.get("type_description_hash", ""), tm.get("serialization_format", "cdr"),
            )
    return out


def metadata_from_files(
    bag_dir: Path, files: list[Path], old: dict[str, Any] | None = None
) -> dict[str, Any]:
    """A fresh ``metadata.yaml`` mapping from the summaries of complete ``files``."""
    topics: dict[str, list[Any]] = {}
    metas: list[FileMeta] = []
    for f in files:
        s = read_summary(f)
        st = s.statistics
        n = st.message_count if st else 0
        start = st.message_start_time if st and n else 0
        end = st.message_end_time if st and n else 0
        metas.append(FileMeta(os.path.relpath(f, bag_dir), start, end - start, n))
        for cid, ch in s.channels.items():
            schema = s.schemas.get(ch.schema_id)
            entry = topics.setdefault(ch.topic, [TopicMeta(
                ch.topic, schema.name if schema else "",
                qos_from_yaml(ch.metadata.get("offered_qos_profiles", "")),
                ch.metadata.get("topic_type_hash", ""), ch.message_encoding,
            ), 0])
            entry[1] += st.channel_message_counts.get(cid, 0) if st else 0
    old = old or {}
    return build_metadata(
        [(m, n) for m, n in topics.values()], metas, old.get("custom_data"), old.get("ros_distro")
    )


def recover_bag(path: str | os.PathLike[str], keep_damaged: bool = True) -> RecoverReport:
    """Rebuild every incomplete file of a bag (directory or ``.mcap``) and its metadata."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"no bag at {p}")
    old = read_metadata(p) if p.is_dir() else None
    known = _known_topics(old)
    report = RecoverReport(str(p))
    files = [f for f in bag_files(p) if ".recovering." not in f.name]
    for f in files:
        if is_complete(f):
            n = read_summary(f).statistics
            report.files.append(FileReport(str(f), "ok", n.message_count if n else 0))
        else:
            try:
                report.files.append(_rebuild_file(f, known, keep_damaged))
            except OSError as exc:
                raise BagError(f"cannot rewrite {f}: {exc.strerror or exc}") from exc
    report.message_count = sum(f.messages for f in report.files)
    if p.is_dir():
        try:
            write_metadata(p, metadata_from_files(p, files, old))
        except OSError as exc:
            raise BagError(f"cannot write {p / 'metadata.yaml'}: {exc.strerror or exc}") from exc
    return report
