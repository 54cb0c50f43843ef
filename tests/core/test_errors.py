"""`plural`: the counts of every command's messages ("1 clip", not "1 clips" or "1 clip(s)")."""

from __future__ import annotations

import pytest

from prism.core.errors import plural


@pytest.mark.parametrize("n, noun, many, text", [
    (1, "clip", None, "1 clip"), (0, "clip", None, "0 clips"), (28, "triplet", None, "28 triplets"),
    (1, "c3vd clip", None, "1 c3vd clip"), (2, "entry", "entries", "2 entries"), (1, "entry", "entries", "1 entry"),
])
def test_plural_says_the_count_with_the_nouns_number(n, noun, many, text):
    assert plural(n, noun, many) == text
