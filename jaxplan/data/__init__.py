"""jaxplan.data: offline datasets (D4RL / Minari files), normalizers, and training windows."""

from jaxplan.data.dataset import Dataset, DatasetError, concatenate
from jaxplan.data.formats import load_d4rl, load_minari, save_d4rl
from jaxplan.data.episode_split import split_episodes
from jaxplan.data.normalizers import (
    NORMALIZER_KINDS,
    CDFNormalizer,
    GaussianNormalizer,
    MinMaxNormalizer,
    Normalizer,
    fit_normalizer,
    normalizer_from_dict,
    normalizer_to_dict,
)
from jaxplan.data.windows import (
    Transitions,
    WindowData,
    discounted_returns,
    gather_windows,
    make_window_data,
    normalize_transitions,
    sample_transitions,
    sample_windows,
    transition_arrays,
    windows_per_episode,
)

__all__ = [
    "Dataset",
    "DatasetError",
    "concatenate",
    "load_d4rl",
    "load_minari",
    "save_d4rl",
    "NORMALIZER_KINDS",
    "CDFNormalizer",
    "GaussianNormalizer",
    "MinMaxNormalizer",
    "Normalizer",
    "fit_normalizer",
    "normalizer_from_dict",
    "normalizer_to_dict",
    "Transitions",
    "WindowData",
    "discounted_returns",
    "gather_windows",
    "make_window_data",
    "normalize_transitions",
    "sample_transitions",
    "sample_windows",
    "split_episodes",
    "transition_arrays",
    "windows_per_episode",
]
