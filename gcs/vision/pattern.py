"""Ring-pattern geometry and the ID code (paper Sect. 3, Fig. 1; IDs are our addition).

The paper's pattern is a black ring (outer diameter d_o) around a white disc (diameter d_i) on
white paper.  In the paper, mistaking one MAV for another caused outliers, so patterns here may
carry an ID.

ID scheme (our choice, documented): the black ring holds ``CODE_CELLS`` = 16 equal angular
sectors of an annulus between radii ``code_r0`` and ``code_r1`` (fractions of the outer
radius, see :class:`PatternGeometry`); a sector is printed white for a 1 bit and stays black
for a 0.  Black margins inside and outside the code annulus keep the ring one connected black
segment and leave its outer boundary and the white inner disc untouched, so detection and pose
(eqs. 1-7) work exactly as for a plain ring; a plain ring reads as all zeros = "no ID".

The code is read by sampling the annulus' mid radius around the ellipse; it is rotation
invariant because decoding compares the 16 read bits with every cyclic rotation of every code
word.  Code words are aperiodic (so the best rotation also gives the pattern's in-plane angle)
and any two differ in at least ``MIN_DISTANCE`` bits under every rotation; a read is accepted
only at Hamming distance <= ``MAX_CORRECTABLE`` from exactly one word, so a wrong ID needs at
least ``MIN_DISTANCE - MAX_CORRECTABLE`` bit errors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WHYCON_INNER_OUTER_RATIO = 50.0 / 122.0
"""Default d_i / d_o, the WhyCon standard pattern."""

CODE_R0_FRACTION, CODE_R1_FRACTION = 0.356, 0.627
"""Default code annulus: from 35.6 % to 62.7 % of the way across the black ring, i.e. radii
0.62 and 0.78 of the outer radius for the standard 50/122 ring, black margins of 0.21 R inside
(to the white disc) and 0.22 R outside (to the outer edge).  Chosen on rendered frames (Caspa
lens, blur 0.6 px, tilt <= 35 deg; docs/BENCHMARKS.md): a white cell closer than about one blur
width to the white disc joins it in the inner flood fill (area-ratio test fails), one close to
the outer edge breaks the outer boundary; a 0.557..0.852 layout (margins 0.147 R) lets only
51 % of ID patterns be detected at 4-5 m, this one 98 %.  The price is a narrower
code ring: IDs are read out to ~3 m at 640x480 instead of ~3.5 m."""
CODE_CELLS = 16
MIN_DISTANCE = 4
MAX_CORRECTABLE = 1
MIN_ONES, MAX_ONES = 4, 12


@dataclass(frozen=True, slots=True)
class PatternGeometry:
    """Physical layout of a ring pattern.

    outer_diameter_m: d_o, outer diameter of the black ring [m] (paper: 0.18 m).
    inner_diameter_m: d_i, diameter of the white inner disc [m]; default d_o * 50/122.
    code_r0, code_r1: inner/outer radius of the ID code annulus as fractions of d_o / 2
        (default: :data:`CODE_R0_FRACTION`, :data:`CODE_R1_FRACTION` of the way across the ring).
    margin: white paper around the ring, as a fraction of d_o on each side.
    """

    outer_diameter_m: float
    inner_diameter_m: float | None = None
    code_r0: float | None = None
    code_r1: float | None = None
    margin: float = 0.15

    def __post_init__(self) -> None:
        if not self.outer_diameter_m > 0:
            raise ValueError(f"outer diameter must be > 0 m, got {self.outer_diameter_m}")
        if self.inner_diameter_m is None:
            object.__setattr__(
                self, "inner_diameter_m", self.outer_diameter_m * WHYCON_INNER_OUTER_RATIO
            )
        assert self.inner_diameter_m is not None
        if not 0 < self.inner_diameter_m < self.outer_diameter_m:
            raise ValueError(
                f"inner diameter must be in (0, {self.outer_diameter_m}) m, "
                f"got {self.inner_diameter_m}"
            )
        k = self.ratio
        if self.code_r0 is None:
            object.__setattr__(self, "code_r0", k + CODE_R0_FRACTION * (1.0 - k))
        if self.code_r1 is None:
            object.__setattr__(self, "code_r1", k + CODE_R1_FRACTION * (1.0 - k))

    @property
    def ratio(self) -> float:
        """d_i / d_o."""
        assert self.inner_diameter_m is not None
        return self.inner_diameter_m / self.outer_diameter_m

    @property
    def code_mid(self) -> float:
        """Radius (fraction of d_o/2) at which the code is sampled."""
        assert self.code_r0 is not None and self.code_r1 is not None
        return 0.5 * (self.code_r0 + self.code_r1)

    def code_white_fraction(self, pattern_id: int | None) -> float:
        """Fraction of the black ring's area printed white by the code of ``pattern_id``."""
        if pattern_id is None:
            return 0.0
        assert self.code_r0 is not None and self.code_r1 is not None
        ones = bin(code_word(pattern_id)).count("1")
        annulus = (self.code_r1**2 - self.code_r0**2) * ones / CODE_CELLS
        return annulus / (1.0 - self.ratio**2)


def _rotations(word: int) -> list[int]:
    n = CODE_CELLS
    mask = (1 << n) - 1
    return [((word << s) | (word >> (n - s))) & mask for s in range(n)]


def _distance(a: int, b: int) -> int:
    return min(bin(a ^ r).count("1") for r in _rotations(b))


def build_codebook() -> tuple[int, ...]:
    """Construct the ID code words, index = pattern ID (deterministic greedy construction).

    Candidates are the canonical (smallest) rotations of aperiodic 16-bit words with
    MIN_ONES..MAX_ONES ones, in increasing order; a candidate is kept when it differs from every
    word kept so far by at least MIN_DISTANCE bits under every rotation.
    """
    words: list[int] = []
    seen: set[int] = set()
    for w in range(1, 1 << CODE_CELLS):
        rots = _rotations(w)
        canon = min(rots)
        if canon in seen:
            continue
        seen.add(canon)
        ones = bin(canon).count("1")
        if not MIN_ONES <= ones <= MAX_ONES or len(set(rots)) != CODE_CELLS:
            continue
        if all(_distance(canon, other) >= MIN_DISTANCE for other in words):
            words.append(canon)
    return tuple(words)


def codebook() -> tuple[int, ...]:
    """The ID code words (``CODEBOOK``, which a test checks against :func:`build_codebook`)."""
    return CODEBOOK


def code_word(pattern_id: int) -> int:
    """The 16-bit code word of ``pattern_id`` (bit i = sector i, counter-clockwise in the
    pattern's own frame, starting at its x axis)."""
    book = codebook()
    if not 0 <= pattern_id < len(book):
        raise ValueError(f"pattern ID must be in 0..{len(book) - 1}, got {pattern_id}")
    return book[pattern_id]


def code_bits(pattern_id: int) -> np.ndarray:
    """Code of ``pattern_id`` as a bool array of CODE_CELLS sectors."""
    w = code_word(pattern_id)
    return np.array([(w >> i) & 1 for i in range(CODE_CELLS)], dtype=bool)


def decode_bits(bits: np.ndarray) -> tuple[int | None, int]:
    """Decode CODE_CELLS bits read around the ring.

    Returns ``(pattern_id, shift)``: the ID (None when the read is all zeros = plain ring, or not
    uniquely within MAX_CORRECTABLE bits of one word) and the cyclic shift s such that sector i of
    the read corresponds to code sector (i + s) mod CODE_CELLS, i.e. the in-plane rotation in
    units of 2*pi/CODE_CELLS.
    """
    bits = np.asarray(bits, dtype=bool).ravel()
    if bits.size != CODE_CELLS:
        raise ValueError(f"expected {CODE_CELLS} bits, got {bits.size}")
    read = sum(1 << i for i in range(CODE_CELLS) if bits[i])
    if read == 0:
        return None, 0
    best: list[tuple[int, int, int]] = []  # (distance, id, shift)
    for pid, word in enumerate(codebook()):
        for s, rot in enumerate(_rotations(word)):
            d = bin(read ^ rot).count("1")
            if d <= MAX_CORRECTABLE:
                best.append((d, pid, s))
    ids = {pid for _, pid, _ in best}
    if len(ids) != 1:
        return None, 0
    d, pid, s = min(best)
    # _rotations(word)[s] is the word rotated left by s: read bit i == code bit (i - s).
    return pid, (-s) % CODE_CELLS


# fmt: off
CODEBOOK: tuple[int, ...] = (
    0x000F, 0x0033, 0x0055, 0x00A5, 0x00C3, 0x00FF, 0x016D, 0x0249, 0x0317, 0x032B,
    0x03CF, 0x03F3, 0x046B, 0x049D, 0x051B, 0x0547, 0x05A3, 0x05C9, 0x067D, 0x0687,
    0x06BB, 0x07AD, 0x07D5, 0x0889, 0x091D, 0x0953, 0x09AF, 0x09B1, 0x09C5, 0x0A5F,
    0x0ABD, 0x0AE7, 0x0B75, 0x0BD9, 0x0C3F, 0x0CCF, 0x0CF5, 0x0D97, 0x0E73, 0x0E91,
    0x0EE9, 0x0F27, 0x0FFF, 0x1177, 0x126F, 0x12D7, 0x139D, 0x13E5, 0x1453, 0x15B9,
    0x173F, 0x17DB, 0x18DD, 0x194F, 0x1AFB, 0x1B39, 0x1DA5, 0x1E9F, 0x2AAB, 0x2AD3,
    0x2B2D, 0x2DBD, 0x2DDB, 0x2F5D, 0x33FF, 0x34FB, 0x355F, 0x376B, 0x3DEF, 0x56FF,
    0x5DDF,
)
# fmt: on
"""The 71 code words (16 cells, pairwise rotation distance >= 4); ID i is CODEBOOK[i]."""
