"""Keep Hugging Face caches out of the home folder during tests.

Reading a LeRobot dataset makes `datasets` build an Arrow copy of its parquet files in
HF_DATASETS_CACHE (~/.cache/huggingface/datasets): one copy per distinct dataset folder, which tests
create by the dozen. Import the fixture into a test module to point that cache (for this process and
for the CLI subprocesses it starts) at a temporary folder.
"""

import os

import pytest


@pytest.fixture(scope="module", autouse=True)
def isolated_hf_caches(tmp_path_factory):
    import datasets.config

    folder = tmp_path_factory.mktemp("hf_datasets_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HF_DATASETS_CACHE", str(folder))
        mp.setattr(datasets.config, "HF_DATASETS_CACHE", str(folder))
        yield folder
    assert "HF_DATASETS_CACHE" not in os.environ or os.environ["HF_DATASETS_CACHE"] != str(folder)
