"""MCAP datasets: one topic per stream, protobuf messages, zstd chunks, a summary for fast seeking.

Topics (log time = simulated time on one dataset-wide clock, so episodes play back one after another):
    /episode                     dcwm.EpisodeEvent   "start" (info JSON) and "end" (length, return, success)
    /observation/state           dcwm.Vector         T+1 per episode
    /action                      dcwm.Vector         T per episode
    /reward                      dcwm.Reward         reward, success, terminated, truncated after each action
    /observation/images/<cam>    foxglove.CompressedImage (PNG: lossless, so conversions round-trip exactly)
Metadata records `dcwm.dataset` (the DatasetMetadata JSON) and `dcwm.episode` (one per episode); the
resolved config is the attachment `config.yaml`. Protobuf rather than JSON because MCAP's cost is per
message in Python (protobuf ≈ 3.5x JSON's rate), and because Foxglove and Rerun decode it from the
embedded schema.

Crash safety: the chunk is closed and flushed after every episode, so a killed writer leaves whole
chunks for every finished episode; the reader streams records and stops cleanly at a torn tail.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from dcwm_pipeline.data import schema
from dcwm_pipeline.data.episode import DatasetMetadata, Episode, episode_from_arrays
from dcwm_pipeline.data.files import prepare_output
from dcwm_pipeline.errors import DcwmError, short

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = "dcwm"


def _dcwm_proto_file() -> descriptor_pb2.FileDescriptorProto:
    F = descriptor_pb2.FieldDescriptorProto
    proto = descriptor_pb2.FileDescriptorProto(name="dcwm/episode.proto", package="dcwm", syntax="proto3")

    def message(name: str, fields: list[tuple[str, int, int]]) -> None:
        msg = proto.message_type.add(name=name)
        for number, (field_name, ftype, label) in enumerate(fields, start=1):
            msg.field.add(name=field_name, number=number, type=ftype, label=label)

    opt, rep = F.LABEL_OPTIONAL, F.LABEL_REPEATED
    message("Vector", [("episode", F.TYPE_UINT32, opt), ("step", F.TYPE_UINT32, opt), ("data", F.TYPE_FLOAT, rep)])
    message(
        "Reward",
        [
            ("episode", F.TYPE_UINT32, opt),
            ("step", F.TYPE_UINT32, opt),
            ("reward", F.TYPE_FLOAT, opt),
            ("success", F.TYPE_BOOL, opt),
            ("terminated", F.TYPE_BOOL, opt),
            ("truncated", F.TYPE_BOOL, opt),
        ],
    )
    message(
        "EpisodeEvent",
        [("episode", F.TYPE_UINT32, opt), ("event", F.TYPE_STRING, opt), ("info_json", F.TYPE_STRING, opt)],
    )
    return proto


class _Messages:
    """Protobuf classes for dcwm's own schemas (built from a descriptor, so no generated code to ship)."""

    def __init__(self) -> None:
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        proto = _dcwm_proto_file()
        pool = descriptor_pool.DescriptorPool()
        pool.Add(proto)
        self.Vector = message_factory.GetMessageClass(pool.FindMessageTypeByName("dcwm.Vector"))
        self.Reward = message_factory.GetMessageClass(pool.FindMessageTypeByName("dcwm.Reward"))
        self.EpisodeEvent = message_factory.GetMessageClass(pool.FindMessageTypeByName("dcwm.EpisodeEvent"))
        self.CompressedImage = CompressedImage
        descriptor_set = descriptor_pb2.FileDescriptorSet()
        descriptor_set.file.append(proto)
        self.dcwm_schema = descriptor_set.SerializeToString()
        self.image_schema = build_file_descriptor_set(CompressedImage).SerializeToString()


def _encode_png(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _encode_jpeg(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def _decode_png(data: bytes) -> np.ndarray:
    """A PNG or JPEG frame as RGB; its size is checked from its header first (`MCAPReader.frame_shapes`)."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


class MCAPWriter:
    """Appends episodes to a new MCAP dataset; `close()` writes the summary section and footer."""

    extension = ".mcap"

    def __init__(
        self,
        path: Path,
        metadata: DatasetMetadata,
        config_text: str = "",
        overwrite: bool = False,
        image_format: str = "png",
    ) -> None:
        self.path = prepare_output(Path(path), overwrite)
        self.metadata = metadata
        self._m = _Messages()
        # png for datasets (lossless, so conversions round-trip); jpeg for inspection logs, ~10x smaller
        self._image_format, self._encode_image = {"png": ("png", _encode_png), "jpeg": ("jpeg", _encode_jpeg)}[
            image_format
        ]
        try:
            self._stream = open(self.path, "wb")
        except OSError as exc:
            raise DcwmError(f"cannot create {self.path}: {exc.strerror}") from None
        self._writer = Writer(self._stream, chunk_size=8 * 1024 * 1024, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="dcwm")
        dcwm_schema = self._writer.register_schema("dcwm.Vector", "protobuf", self._m.dcwm_schema)
        reward_schema = self._writer.register_schema("dcwm.Reward", "protobuf", self._m.dcwm_schema)
        event_schema = self._writer.register_schema("dcwm.EpisodeEvent", "protobuf", self._m.dcwm_schema)
        self._ch_state = self._writer.register_channel("/observation/state", "protobuf", dcwm_schema)
        self._ch_action = self._writer.register_channel("/action", "protobuf", dcwm_schema)
        self._ch_reward = self._writer.register_channel("/reward", "protobuf", reward_schema)
        self._ch_episode = self._writer.register_channel("/episode", "protobuf", event_schema)
        self._ch_images: dict[str, int] = {}
        if metadata.cameras:
            image_schema = self._writer.register_schema("foxglove.CompressedImage", "protobuf", self._m.image_schema)
            for cam in metadata.cameras:
                self._ch_images[cam] = self._writer.register_channel(
                    f"/observation/images/{cam}", "protobuf", image_schema
                )
        self._writer.add_metadata("dcwm.dataset", {"metadata": metadata.to_json()})
        if config_text:
            self._writer.add_attachment(0, 0, "config.yaml", "application/yaml", config_text.encode())
        self._dt_ns = int(round(1e9 / metadata.control_freq))
        self._clock_ns = 0
        self._episodes = 0
        self._failed = False
        self._writer.flush()
        self._stream.flush()
        self._durable = self._stream.tell()  # where the last whole episode (or the header) ends

    def write(self, episode: Episode) -> None:
        try:
            self._write(episode)
        except DcwmError:
            raise
        except BaseException:
            self._failed = True  # a full disk mid-episode: close() cuts the file back to the last whole episode
            raise
        self._durable = self._stream.tell()

    def _write(self, episode: Episode) -> None:
        md, m, w = self.metadata, self._m, self._writer
        md.check_writable(episode, f"episode {self._episodes}")
        if set(episode.images) != set(self._ch_images):
            raise DcwmError(
                f"episode {self._episodes} has cameras {sorted(episode.images)}, dataset has {sorted(self._ch_images)}"
            )
        e, T, t0, dt = self._episodes, episode.length, self._clock_ns, self._dt_ns
        w.add_message(
            self._ch_episode,
            t0,
            m.EpisodeEvent(
                episode=e, event="start", info_json=json.dumps(episode.info, sort_keys=True)
            ).SerializeToString(),
            t0,
            e,
        )
        obs, act, rew = episode.observations, episode.actions, episode.rewards
        term, trunc, succ = episode.terminations, episode.truncations, episode.success
        for k in range(T + 1):
            t = t0 + k * dt
            if k > 0:
                w.add_message(
                    self._ch_reward,
                    t,
                    m.Reward(
                        episode=e,
                        step=k - 1,
                        reward=float(rew[k - 1]),
                        success=bool(succ[k - 1]),
                        terminated=bool(term[k - 1]),
                        truncated=bool(trunc[k - 1]),
                    ).SerializeToString(),
                    t,
                    k - 1,
                )
            w.add_message(self._ch_state, t, m.Vector(episode=e, step=k, data=obs[k]).SerializeToString(), t, k)
            for cam, channel in self._ch_images.items():
                image = m.CompressedImage(
                    frame_id=cam, format=self._image_format, data=self._encode_image(episode.images[cam][k])
                )
                image.timestamp.FromNanoseconds(t)
                w.add_message(channel, t, image.SerializeToString(), t, k)
            if k < T:
                w.add_message(self._ch_action, t, m.Vector(episode=e, step=k, data=act[k]).SerializeToString(), t, k)
        t_end = t0 + T * dt
        summary = {
            "length": T,
            "return": episode.total_return,
            "success_any": episode.success_any,
            "success_final": episode.success_final,
        }
        w.add_message(
            self._ch_episode,
            t_end,
            m.EpisodeEvent(episode=e, event="end", info_json=json.dumps(summary)).SerializeToString(),
            t_end,
            e,
        )
        w.add_metadata(
            "dcwm.episode",
            {
                "index": str(e),
                "info": json.dumps(episode.info, sort_keys=True),
                **{k: str(v) for k, v in summary.items()},
            },
        )
        self._writer.flush()  # close the chunk: this episode is now durable
        self._stream.flush()
        self._clock_ns = t_end + dt
        self._episodes += 1

    def add_topic(self, topic: str, schema_name: str, schema_data: bytes) -> int:
        """A channel for messages beyond the dataset's own (protobuf, `schema_data` a FileDescriptorSet)."""
        return self._writer.register_channel(
            topic, "protobuf", self._writer.register_schema(schema_name, "protobuf", schema_data)
        )

    def add_message(self, channel: int, log_time_ns: int, data: bytes, sequence: int = 0) -> None:
        self._writer.add_message(channel, log_time_ns, data, log_time_ns, sequence)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def close(self, complete: bool = True) -> None:
        """Write the summary and footer, also after a producer stopped early, so plain readers open the file.

        When that cannot be done (a write failed, or the disk is full), the file is cut back to the end of its last
        whole episode: it then ends on a record boundary, as a killed writer's does, and reads without --recover.
        A failure is raised only when the caller finished (`complete`); otherwise its own error is the one to tell.
        """
        if self._stream.closed:
            return
        try:
            if self._failed:
                raise OSError("an episode write failed")
            self._writer.finish()
            self._stream.close()
        except BaseException:
            self._cut_back()
            if complete and not self._failed:
                raise

    def _cut_back(self) -> None:
        """Cut the file back to its last whole episode and end it with a footer that names no summary (what the
        MCAP spec allows), so seeking readers open it too; if even that does not fit, end it at the episode."""
        from mcap.data_stream import RecordBuilder

        try:
            self._stream.close()  # its buffer may fail to flush on a full disk; the cut below removes what it left
        except OSError:
            pass
        try:
            os.truncate(self.path, self._durable)
            builder = RecordBuilder()
            DataEnd(data_section_crc=0).write(builder)
            Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
            with open(self.path, "ab") as fh:
                fh.write(builder.end() + MCAP_MAGIC)
        except OSError:
            try:
                os.truncate(self.path, self._durable)
            except OSError:
                pass

    def __enter__(self) -> MCAPWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _EpisodeBuffer:
    """One episode's messages as they stream in."""

    def __init__(self, index: int, info: dict[str, Any]) -> None:
        self.index, self.info = index, info
        self.obs: list[Any] = []
        self.act: list[Any] = []
        self.rewards: list[tuple[float, bool, bool, bool]] = []
        self.images: dict[str, list[bytes]] = {}


class MCAPReader:
    """Reads a dcwm MCAP dataset by streaming its records; works on files a killed writer left behind.

    A writer killed between episodes leaves a file that ends on a record boundary: it opens, with
    `complete = False`. A file cut inside a record (a broken copy or download) is refused unless
    `recover=True`, which keeps the episodes before the cut. Vectors are decoded at open; PNG frames
    stay encoded until an episode is asked for with its images, and their size is read from their headers first.
    """

    def __init__(self, path: Path, recover: bool = False) -> None:
        self.path = schema.regular_file(Path(path), "an MCAP dataset")
        with open(self.path, "rb") as fh:
            if fh.read(8) != MCAP_MAGIC:
                raise DcwmError(f"{self.path} is not an MCAP file")
            if fh.read(1) not in (b"\x01", b""):  # a Header record follows the magic; zeros would stream for minutes
                raise DcwmError(f"{self.path} is a corrupt MCAP file (no header record after the magic bytes)")
        m = _Messages()
        where = str(self.path)
        self.metadata: DatasetMetadata | None = None
        self.config_text = ""
        self.complete = False
        self.truncated_reason: str | None = None
        self._episodes: list[tuple[_EpisodeBuffer, dict[str, Any]]] = []
        topics: dict[int, str] = {}
        current: _EpisodeBuffer | None = None
        size = self.path.stat().st_size
        intact_bytes = 0
        with open(self.path, "rb") as fh:
            try:
                for record in StreamReader(fh, validate_crcs=True).records:
                    intact_bytes = fh.tell()
                    if isinstance(record, Channel):
                        topics[record.id] = record.topic
                    elif isinstance(record, Metadata) and record.name == "dcwm.dataset":
                        self.metadata = DatasetMetadata.from_json(record.metadata.get("metadata", ""), where=where)
                    elif isinstance(record, Attachment) and record.name == "config.yaml":
                        self.config_text = schema.text(record.data, f"{where}: the config.yaml attachment")
                    elif isinstance(record, Footer):
                        self.complete = record.summary_start > 0  # a footer without a summary: a writer cut back
                    elif isinstance(record, Message):
                        topic = topics.get(record.channel_id, "")
                        if topic == "/episode":
                            event = m.EpisodeEvent.FromString(record.data)
                            if event.event == "start":
                                n = len(self._episodes)
                                current = _EpisodeBuffer(
                                    event.episode,
                                    schema.json_object(event.info_json or "{}", f"{where}: episode {n}'s info"),
                                )
                            elif event.event == "end" and current is not None:
                                self._episodes.append(
                                    (
                                        current,
                                        schema.json_object(
                                            event.info_json or "{}", f"{where}: episode {len(self._episodes)}'s summary"
                                        ),
                                    )
                                )
                                current = None
                        elif current is None:
                            continue
                        elif topic == "/observation/state":
                            current.obs.append(m.Vector.FromString(record.data).data)
                        elif topic == "/action":
                            current.act.append(m.Vector.FromString(record.data).data)
                        elif topic == "/reward":
                            r = m.Reward.FromString(record.data)
                            current.rewards.append((r.reward, r.terminated, r.truncated, r.success))
                        elif topic.startswith("/observation/images/"):
                            cam = topic[len("/observation/images/") :]
                            current.images.setdefault(cam, []).append(m.CompressedImage.FromString(record.data).data)
            except DcwmError:  # a record that reads but breaks the schema
                raise
            except Exception as exc:  # a torn tail from a killed writer, or struct/protobuf errors in a corrupt record
                self.truncated_reason = f"{type(exc).__name__}: {short(exc)}"
        if self.metadata is None:
            if self.truncated_reason and not self._episodes and not topics:
                raise DcwmError(f"{self.path} is a corrupt or truncated MCAP file ({self.truncated_reason})")
            raise DcwmError(f"{self.path} is MCAP but not a dcwm dataset (no dcwm.dataset metadata record)")
        if self.truncated_reason and intact_bytes < size and not recover:
            raise DcwmError(
                f"{self.path} is truncated or corrupt at byte {intact_bytes} of {size}; the {len(self._episodes)} "
                "episodes before it are intact (inspect --recover shows them)"
            )
        if not self.complete and self.truncated_reason is None:
            self.truncated_reason = "no footer or no summary (the writer did not finish)"

    def __len__(self) -> int:
        return len(self._episodes)

    def frame_shapes(self, index: int) -> dict[str, tuple[int, ...]]:
        """camera → [n, H, W, 3] of episode `index`'s frames, from their PNG/JPEG headers: no pixel is decoded."""
        buf, _summary = self._episodes[index]
        return {
            cam: schema.encoded_frames_shape(frames, f"{self.path}: episode {index}'s images/{cam}")
            for cam, frames in buf.images.items()
        }

    def episode(self, index: int, images: bool = True) -> Episode:
        """Episode `index`; its frames are decoded only with `images`, and only once their headers show the size the
        metadata gives (a frame of another size is refused in one line before any pixel is decoded)."""
        buf, _summary = self._episodes[index]
        where = f"{self.path} episode {index}"
        md = self.metadata
        if images:
            refused = md.frame_problems(self.frame_shapes(index))
            if refused:
                raise DcwmError(f"{self.path}: episode {index}: {refused[0]}; refused before decoding")
        obs_dim = schema.equal_lengths(buf.obs, "/observation/state", where)
        act_dim = schema.equal_lengths(buf.act, "/action", where)
        rewards = np.array([r[0] for r in buf.rewards], dtype=np.float32)
        flags = np.array([r[1:] for r in buf.rewards], dtype=bool).reshape(-1, 3)
        arrays = {  # a topic without messages is an empty array, which Episode.problems reports
            "observations": np.array(buf.obs, dtype=np.float32).reshape(
                len(buf.obs), md.obs_dim if obs_dim is None else obs_dim
            ),
            "actions": np.array(buf.act, dtype=np.float32).reshape(
                len(buf.act), md.act_dim if act_dim is None else act_dim
            ),
            "rewards": rewards,
            "terminations": flags[:, 0],
            "truncations": flags[:, 1],
            "success": flags[:, 2],
        }
        try:
            frames = (
                {cam: np.stack([_decode_png(b) for b in data]) for cam, data in buf.images.items()} if images else {}
            )
        except Exception as exc:
            raise DcwmError(f"{self.path}: episode {index} has an undecodable image ({short(exc)})") from None
        return episode_from_arrays(arrays, frames, buf.info)

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.episode(i)

    def close(self) -> None:
        self._episodes.clear()

    def __enter__(self) -> MCAPReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
