"""Episodes and their sampling (splits and the versioned dataset build on these)."""

from skena_bench.core import Episode
from skena_bench.dataset.sampling import SEEN_SCENE_SEEDS, UNSEEN_SCENE_SEEDS, EpisodeConstraints, sample_episode

__all__ = ["SEEN_SCENE_SEEDS", "UNSEEN_SCENE_SEEDS", "Episode", "EpisodeConstraints", "sample_episode"]
