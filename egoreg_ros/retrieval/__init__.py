"""Image retrieval: the top-K database images of the map for a query frame
(:mod:`.visual_words`: Philbin-style visual words, tf-idf, inverted file)."""
from .visual_words import RetrievalIndex, Vocabulary  # noqa: F401
