import dataclasses

import h5py
import numpy as np
import pytest
from conftest import METADATA, assert_same_episode, make_episode

from dcwm_pipeline.data import DatasetMetadata, HDF5Reader, HDF5Writer, MCAPWriter, open_dataset
from dcwm_pipeline.data.summary import summarize, validate
from dcwm_pipeline.errors import DcwmError


def test_hdf5_and_mcap_hold_equal_arrays_and_metadata(small_datasets):
    with open_dataset(small_datasets["hdf5"]) as h, open_dataset(small_datasets["mcap"]) as m:
        assert h.complete and m.complete
        assert h.metadata == m.metadata
        assert h.metadata.cameras == ("corner2",) and h.metadata.image_size == (32, 32)
        assert h.metadata.policy == {
            "policy": "scripted",
            "expert": "SawyerReachV3Policy",
            "noise": 0.1,
            "epsilon": 0.05,
        }
        assert h.config_text == m.config_text and "action_repeat: 2" in h.config_text
        assert len(h) == len(m) == 3
        for i in range(3):
            a, b = h.episode(i), m.episode(i)
            assert_same_episode(a, b)
            assert a.observations.shape == (101, 39) and a.images["corner2"].shape == (101, 32, 32, 3)
            assert a.info["seed"] == 7 + i


def test_hdf5_layout_is_minari_style(small_datasets):
    with h5py.File(small_datasets["hdf5"], "r") as f:
        assert sorted(f.keys()) == ["episode_0", "episode_1", "episode_2"]
        ep = f["episode_0"]
        assert ep["observations"].shape == (101, 39) and ep["actions"].shape == (100, 4)
        assert ep["infos/success"].shape == (100,) and ep["images/corner2"].shape == (101, 32, 32, 3)
        assert ep["observations"].compression == "gzip" and ep["observations"].chunks is not None
        assert f.attrs["total_episodes"] == 3 and f.attrs["total_steps"] == 300 and f.attrs["complete"]


def test_mcap_has_topics_summary_attachment_and_metadata_records(small_datasets):
    from mcap.reader import make_reader

    with open(small_datasets["mcap"], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: reader.get_summary().schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics == {
            "/observation/state": "dcwm.Vector",
            "/action": "dcwm.Vector",
            "/reward": "dcwm.Reward",
            "/episode": "dcwm.EpisodeEvent",
            "/observation/images/corner2": "foxglove.CompressedImage",
        }
        counts = {summary.channels[k].topic: v for k, v in summary.statistics.channel_message_counts.items()}
        assert counts["/action"] == 300 and counts["/observation/state"] == 303 and counts["/episode"] == 6
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        assert [a.name for a in reader.iter_attachments()] == ["config.yaml"]
        names = [m.name for m in reader.iter_metadata()]
        assert names.count("dcwm.dataset") == 1 and names.count("dcwm.episode") == 3
        times = [msg.log_time for _, _, msg in reader.iter_messages(topics=["/observation/state"])]
        assert times == sorted(times) and times[1] - times[0] == 25_000_000  # 40 Hz control


@pytest.mark.parametrize("writer_cls", [HDF5Writer, MCAPWriter])
def test_writers_round_trip_and_refuse_bad_episodes(tmp_path, writer_cls):
    path = tmp_path / f"d{writer_cls.extension}"
    episodes = [make_episode(seed=s) for s in range(3)]
    with writer_cls(path, METADATA) as writer:
        for ep in episodes:
            writer.write(ep)
        bad = make_episode()
        bad.observations[2, 1] = np.nan
        with pytest.raises(DcwmError, match="non-finite"):
            writer.write(bad)
        with pytest.raises(DcwmError, match="observation size"):
            writer.write(make_episode(obs_dim=4))
    with open_dataset(path) as reader:
        assert len(reader) == 3
        for a, b in zip(episodes, reader):
            assert_same_episode(a, b)
        assert validate(reader).ok
    with pytest.raises(DcwmError, match="already exists"):
        writer_cls(path, METADATA)
    writer_cls(path, METADATA, overwrite=True).close()
    with open_dataset(path) as reader:
        assert len(reader) == 0 and not validate(reader).ok


@pytest.mark.parametrize("fmt", ["hdf5", "mcap", "lerobot", "minari"])
def test_every_writer_refuses_frames_of_another_size_than_image_size(tmp_path, fmt):
    """A reader refuses frames of another size than the metadata's image_size, so no writer may write them."""
    from dcwm_pipeline.data import FORMATS, create_writer

    md = dataclasses.replace(METADATA, cameras=("cam",), image_size=(8, 8))
    suffix = {"lerobot": ".lerobot", "minari": "-v0"}.get(fmt, FORMATS[fmt].extension if fmt != "minari" else "")
    good, big = make_episode(), make_episode(seed=1)
    good.images = {"cam": np.zeros((6, 8, 8, 3), np.uint8)}
    big.images = {"cam": np.zeros((6, 16, 8, 3), np.uint8)}
    writer = create_writer(fmt, tmp_path / f"d{suffix}", md)
    try:
        writer.write(good)
        with pytest.raises(DcwmError, match="images/cam frames are 16×8 px, the metadata's image_size is 8×8"):
            writer.write(big)
    finally:
        writer.close()
    with open_dataset(tmp_path / f"d{suffix}") as reader:
        assert len(reader) == 1 and validate(reader).ok


def test_episode_problems_catch_boundaries_shapes_and_ranges():
    ep = make_episode()
    assert ep.problems() == []
    ep.truncations[-1] = False
    assert "neither terminated nor truncated" in ep.problems()[0]
    ep = make_episode()
    ep.terminations[1] = True
    assert any("ends early" in p for p in ep.problems())
    ep = make_episode()
    ep.actions[0, 0] = 1.5
    assert any("leave [-1, 1]" in p for p in ep.problems())
    ep = make_episode()
    ep.observations = ep.observations[:-1]
    assert any("T+1" in p for p in ep.problems())


def test_validate_reports_nan_written_behind_our_back(tmp_path, small_datasets):
    import shutil

    path = tmp_path / "nan.hdf5"
    shutil.copy(small_datasets["hdf5"], path)
    with h5py.File(path, "r+") as f:
        f["episode_1/rewards"][3] = np.nan
    with open_dataset(path, allow_damaged=True) as reader:
        report = validate(reader)
    assert not report.ok and report.problems == [
        "damaged: episode_1: the sha256 of rewards differs from the one recorded when it was written"
    ]
    with h5py.File(path, "r+") as f:  # a file from before the digests: the values themselves are checked
        for name in f:
            del f[name].attrs["sha256"]
    with open_dataset(path) as reader:
        report = validate(reader)
    assert not report.ok and report.problems == ["episode 1: rewards has 1 non-finite values (first at row 3)"]


def test_corrupt_truncated_foreign_and_missing_files_are_user_errors(tmp_path, small_datasets):
    data = small_datasets["hdf5"].read_bytes()
    cases = {
        "cut.hdf5": (data[: len(data) // 2], "corrupt or truncated HDF5"),
        "noise.hdf5": (b"\x89HDF\r\n\x1a\n" + b"\x00" * 500, "corrupt or truncated HDF5"),
        "text.mcap": (b"hello world", "neither an HDF5 nor an MCAP"),
        "empty.hdf5": (b"", "is empty"),
    }
    mcap = small_datasets["mcap"].read_bytes()
    cases["cut.mcap"] = (mcap[: int(len(mcap) * 0.6)], "truncated or corrupt at byte")
    cases["head.mcap"] = (mcap[:20], "corrupt or truncated MCAP")
    for name, (content, message) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(DcwmError, match=message):
            open_dataset(tmp_path / name)
    with h5py.File(tmp_path / "foreign.hdf5", "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(DcwmError, match="not a dcwm dataset"):
        open_dataset(tmp_path / "foreign.hdf5")
    with pytest.raises(DcwmError, match="not found"):
        open_dataset(tmp_path / "missing.hdf5")


def test_cut_mcap_recovers_the_episodes_before_the_cut(tmp_path, small_datasets):
    mcap = small_datasets["mcap"].read_bytes()
    (tmp_path / "cut.mcap").write_bytes(mcap[: int(len(mcap) * 0.8)])
    with open_dataset(tmp_path / "cut.mcap", recover=True) as reader, open_dataset(small_datasets["mcap"]) as full:
        assert not reader.complete and 1 <= len(reader) < 3
        for i in range(len(reader)):
            assert_same_episode(reader.episode(i), full.episode(i))


def test_summary_counts_and_metadata_json_round_trip(small_datasets):
    with open_dataset(small_datasets["hdf5"]) as reader:
        s = summarize(reader)
        assert s.episodes == 3 and s.steps == 300 and s.complete and s.image_shapes == {"corner2": [32, 32, 3]}
        md = reader.metadata
    assert DatasetMetadata.from_json(md.to_json()) == md
    with pytest.raises(DcwmError, match="lacks"):
        DatasetMetadata.from_json('{"env_id": "x"}')
    assert dataclasses.replace(md, seed=1) != md


def test_hdf5_reader_skips_a_half_written_episode(tmp_path):
    path = tmp_path / "half.hdf5"
    writer = HDF5Writer(path, METADATA)
    writer.write(make_episode())
    writer._file.create_group("episode_1").create_dataset("observations", data=np.zeros((6, 3)))
    writer._file.flush()
    writer._file.close()  # simulates the state a kill leaves: no 'complete' on the group or the file
    with HDF5Reader(path) as reader:
        assert len(reader) == 1 and reader.incomplete_groups == ["episode_1"] and not reader.complete
        report = validate(reader)
        assert report.ok and len(report.warnings) == 2
