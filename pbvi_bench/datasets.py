"""Expert demonstration datasets: the public name for loading, checking, collecting and exporting.

    from pbvi_bench import datasets

    train = datasets.load("pbvi/Swimmer-v0", "train")  # checks the file's SHA-256 first
    t = datasets.transitions("pbvi/Swimmer-v0", "train")  # aligned transitions, for d3rlpy or torch

This module only re-exports; the code lives in three modules:

- `pbvi_bench.demonstrations`: the data and its store, without Gymnasium or stable-baselines3.
  The `Demonstrations` container, `load`, `list`, `verify`, the data folder (`data_dir`), the
  manifest (`read_manifest`, `record_entry`), the checksummed `.npz` files (`write_split`,
  `write_arrays`, `sha256_of`, `verify_file`), `splits_for`, `dataset_id` and the format's
  constants (`FORMAT_VERSION`, `STEP_FIELDS`, ...).
- `pbvi_bench.collect`: making the data with the environments and the experts. `collect` and
  `collect_episodes` (collection from the committed experts, with its seeds `SPLIT_SEEDS` and
  `COLLECTION_SEED`) and `random_policy_return`.
- `pbvi_bench.export`: a shipped split for other tools: `transitions` and the Minari export
  (`export_minari`, `minari_dataset_id`, `ACTION_VARIANTS`).

Code inside the package imports from those modules directly (a learner needs only
`pbvi_bench.demonstrations.Demonstrations`).
"""

from pbvi_bench.collect import (
    ACTION_RECORDS,
    COLLECTION_SEED,
    NUM_EPISODES,
    SPLIT_SEEDS,
    collect,
    collect_certify,
    collect_episodes,
    random_policy_return,
)
from pbvi_bench.demonstrations import (
    CERTIFY_SPLIT,
    DATASET_VERSION,
    DEFAULT_DATA_DIR,
    FORMAT_VERSION,
    SPLITS,
    STEP_FIELDS,
    DatasetInfo,
    Demonstrations,
    data_dir,
    dataset_id,
    list,
    load,
    read_manifest,
    record_entry,
    recorded_sha256,
    sha256_of,
    splits_for,
    task_folder,
    verify,
    verify_file,
    write_arrays,
    write_split,
)
from pbvi_bench.errors import ChecksumError
from pbvi_bench.export import (
    ACTION_VARIANTS,
    MINARI_AUTHOR_EMAIL,
    export_minari,
    minari_dataset_id,
    transitions,
)

__all__ = [
    # pbvi_bench.demonstrations
    "DATASET_VERSION",
    "DEFAULT_DATA_DIR",
    "FORMAT_VERSION",
    "CERTIFY_SPLIT",
    "SPLITS",
    "STEP_FIELDS",
    "DatasetInfo",
    "Demonstrations",
    "data_dir",
    "dataset_id",
    "list",
    "load",
    "read_manifest",
    "recorded_sha256",
    "record_entry",
    "sha256_of",
    "splits_for",
    "task_folder",
    "verify",
    "verify_file",
    "write_arrays",
    "write_split",
    # pbvi_bench.collect
    "ACTION_RECORDS",
    "COLLECTION_SEED",
    "NUM_EPISODES",
    "SPLIT_SEEDS",
    "collect",
    "collect_certify",
    "collect_episodes",
    "random_policy_return",
    # pbvi_bench.export
    "ACTION_VARIANTS",
    "MINARI_AUTHOR_EMAIL",
    "export_minari",
    "minari_dataset_id",
    "transitions",
    # pbvi_bench.errors: what `load` and `verify` raise on a damaged file
    "ChecksumError",
]
