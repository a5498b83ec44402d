"""Fast lossless PNG encoder for noisy images: Sub filter + one Huffman-only deflate block, in numpy.

Why: the colour and depth images of the target domain carry sensor noise, so deflate's
string matching (zlib levels >= 1) finds almost nothing and costs most of the write time;
what compresses them is entropy coding of the Sub-filtered bytes. This encoder does just
that (what zlib's Z_HUFFMAN_ONLY strategy does, same size within 1 %) with vectorised bit
packing: on 640x480 target frames 1.7-2x faster than libpng + zlib level 1 (run-length strategy),
within 1 % of its size for colour, 6 % larger for depth. The output is a
standard PNG (8-bit RGB / grey or 16-bit grey, one IDAT chunk, zlib stream with one dynamic
Huffman block); any decoder reads it. Deterministic: the bytes depend only on the pixels.

`encode_png(image) -> bytes`: uint8 H x W (grey), H x W x 3 (RGB, in that channel order;
not OpenCV's BGR) or uint16 H x W (native or big-endian byte order).
"""
from __future__ import annotations

import struct
import zlib

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: order in which the code-length code's lengths are sent (RFC 1951, 3.2.7)
_CL_ORDER = (16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15)
_MAX_BITS = 15
#: byte frequencies are counted on every _SAMPLE-th byte pair
_SAMPLE = 8




def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def huffman_lengths(freq: np.ndarray, max_bits: int = _MAX_BITS) -> np.ndarray:
    """Code lengths (<= max_bits) of a complete Huffman code for symbol frequencies `freq` (0 = unused).

    Deterministic (ties broken by symbol order). A tree deeper than max_bits is flattened as in
    JPEG (ITU T.81, K.3 Adjust_BITS), the shortest codes going to the most frequent symbols.
    """
    freq = [int(f) for f in freq]
    used = [s for s, f in enumerate(freq) if f > 0]
    lengths = np.zeros(len(freq), dtype=np.int64)
    n = len(used)
    if n == 1:  # a code needs two symbols; give the single one length 1
        lengths[used] = 1
        return lengths
    # two-queue Huffman construction on the leaves sorted by (frequency, symbol): linear, no heap
    order = sorted(range(n), key=lambda i: (freq[used[i]], used[i]))
    leaf_w = [freq[used[i]] for i in order]
    parent = [0] * (2 * n - 1)
    node_w: list[int] = []
    li = ni = 0
    for node in range(n, 2 * n - 1):
        kids = []
        for _ in range(2):
            if li < n and (ni >= len(node_w) or leaf_w[li] <= node_w[ni]):
                kids.append(order[li])
                w = leaf_w[li]
                li += 1
            else:
                kids.append(n + ni)
                w = node_w[ni]
                ni += 1
            kids.append(w)
        parent[kids[0]] = parent[kids[2]] = node
        node_w.append(kids[1] + kids[3])
    depth = [0] * (2 * n - 1)
    for i in range(2 * n - 3, -1, -1):  # parents have larger ids than their children
        depth[i] = depth[parent[i]] + 1
    leaf = depth[:n]
    if max(leaf) <= max_bits:
        lengths[used] = leaf
        return lengths
    bits = [0] * (max(leaf) + 1)
    for d in leaf:
        bits[d] += 1
    for i in range(len(bits) - 1, max_bits, -1):
        while bits[i] > 0:
            j = i - 2
            while bits[j] == 0:
                j -= 1
            bits[i] -= 2
            bits[i - 1] += 1
            bits[j + 1] += 2
            bits[j] -= 1
    order = sorted(used, key=lambda s: (-freq[s], s))
    k = 0
    for d in range(1, max_bits + 1):
        for _ in range(bits[d]):
            lengths[order[k]] = d
            k += 1
    return lengths


_REV15 = np.array([int(f"{i:015b}"[::-1], 2) for i in range(1 << 15)], dtype=np.uint64)


def canonical_codes(lengths: np.ndarray) -> np.ndarray:
    """Canonical Huffman codes of `lengths` (RFC 1951, 3.2.2), bit-reversed for LSB-first packing."""
    lengths = np.asarray(lengths, dtype=np.int64)
    bl_count = np.bincount(lengths, minlength=_MAX_BITS + 1)
    bl_count[0] = 0
    first = np.zeros(_MAX_BITS + 1, dtype=np.int64)  # first code of each length
    code = 0
    for bits in range(1, _MAX_BITS + 1):
        code = (code + int(bl_count[bits - 1])) << 1
        first[bits] = code
    used = np.flatnonzero(lengths)
    order = used[np.argsort(lengths[used], kind="stable")]  # by length, then by symbol
    ln = lengths[order]
    starts = np.searchsorted(ln, ln, side="left")  # index of the first symbol of the same length
    c = first[ln] + (np.arange(len(order)) - starts)
    codes = np.zeros(len(lengths), dtype=np.uint64)
    codes[order] = _REV15[c << (_MAX_BITS - ln)]  # the top ln of 15 bits, reversed: the low ln bits
    return codes


def _pack(codes: np.ndarray, lengths: np.ndarray) -> bytes:
    """Concatenate variable-length codes (uint64 values, LSB first, each of 1-60 bits) into bytes.

    The codes do not overlap, so a 64-bit word of the stream is the sum of the codes that start
    in it (a difference of running sums, exact modulo 2**64, at the last code of each word) plus
    the spill of the last code of the word before. Every word holds at least one code start.
    """
    end = np.cumsum(lengths, dtype=np.uint64)
    total = int(end[-1])
    start = end
    start -= lengths
    word = start >> np.uint64(6)
    sh = start
    sh &= np.uint64(63)
    lo = codes << sh
    np.cumsum(lo, out=lo)
    last = np.flatnonzero(word[1:] != word[:-1])
    last = np.append(last, len(word) - 1)
    k = len(last)
    out = np.zeros(k + 1, dtype=np.uint64)
    w = out[:k]
    lo.take(last, out=w)
    w[1:] -= w[:-1].copy()
    spill = codes.take(last) >> np.uint64(1)
    spill >>= np.uint64(63) - sh.take(last)  # the bits of the last code that go into the next word
    out[1:] += spill
    return out.astype("<u8", copy=False).tobytes()[:(total + 7) // 8]


def _header_bits(lit_len: np.ndarray) -> list[tuple[int, int]]:
    """(value, bits) fields of the block header up to the data (RFC 1951, 3.2.7)."""
    hlit = max(257, int(np.flatnonzero(lit_len).max()) + 1)
    # BFINAL=1, BTYPE=2 (dynamic); HLIT, HDIST (two distance codes of length 1, never used), HCLEN;
    # the code-length code is fixed: symbols 0-15 of length 4 (a complete code), 16-18 unused
    fields = [(1, 1), (2, 2), (hlit - 257, 5), (2 - 1, 5), (19 - 4, 4)]
    fields += [(0 if sym >= 16 else 4, 3) for sym in _CL_ORDER]
    cl_codes = _CL_CODES
    fields += [(int(cl_codes[length]), 4) for length in list(lit_len[:hlit]) + [1, 1]]
    # merged into chunks of at most 60 bits (the packer's limit)
    chunks: list[tuple[int, int]] = []
    v, n = 0, 0
    for value, bits in fields:
        if n + bits > 60:
            chunks.append((v, n))
            v, n = 0, 0
        v |= value << n
        n += bits
    chunks.append((v, n))
    return chunks


def deflate_huffman(data: np.ndarray) -> bytes:
    """zlib stream (RFC 1950) of uint8 `data`: one final dynamic-Huffman deflate block of literals only."""
    data = np.ascontiguousarray(data, dtype=np.uint8).reshape(-1)
    n = data.size
    pairs = data[:n - (n & 1)].view(np.uint16)  # little endian: low byte = first symbol
    # byte frequencies: on large images from every 8th byte pair, plus 1 for every byte value (so
    # each has a code; within 0.1 % of the size with exact counts on 640x480 target frames, for an
    # eighth of the counting); exact below 2**16 pairs
    step = max(1, min(_SAMPLE, len(pairs) >> 15))
    ph = np.bincount(pairs[::step], minlength=65536).reshape(256, 256)  # [second byte, first byte]
    freq = np.zeros(257, dtype=np.int64)
    freq[:256] = ph.sum(axis=0) + ph.sum(axis=1)
    if step > 1:
        freq[:256] += 1
    elif n & 1:
        freq[data[-1]] += 1
    freq[256] = 1  # end of block
    lit_len = huffman_lengths(freq)
    lit_code = canonical_codes(lit_len)

    # codes of byte pairs (<= 30 bits) by table lookup, then of pairs of pairs (<= 60 bits)
    l8 = lit_len[:256].astype(np.uint64)
    c8 = lit_code[:256]
    pair_len = (l8[None, :] + l8[:, None]).reshape(-1).astype(np.uint8)  # index = second byte << 8 | first
    pair_code = (c8[None, :] | (c8[:, None] << l8[None, :])).reshape(-1)
    pi = pairs.astype(np.intp)  # once, not in each gather
    pl = pair_len.take(pi)
    pc = pair_code.take(pi)
    head = _header_bits(lit_len)
    tail = []
    if len(pairs) & 1:
        tail.append((int(pc[-1]), int(pl[-1])))
    if n & 1:
        tail.append((int(c8[data[-1]]), int(l8[data[-1]])))
    tail.append((int(lit_code[256]), int(lit_len[256])))
    m = len(pairs) // 2
    nh = len(head)
    codes = np.empty(nh + m + len(tail), dtype=np.uint64)
    lengths = np.empty(nh + m + len(tail), dtype=np.uint8)
    codes[:nh], lengths[:nh] = zip(*head)
    codes[nh + m:], lengths[nh + m:] = zip(*tail)
    qc, ql = codes[nh:nh + m], lengths[nh:nh + m]
    np.left_shift(pc[1:2 * m:2], pl[0:2 * m:2], out=qc)
    qc |= pc[0:2 * m:2]
    np.add(pl[0:2 * m:2], pl[1:2 * m:2], out=ql)
    return b"".join((b"\x78\x01", _pack(codes, lengths), struct.pack(">I", zlib.adler32(data))))


def sub_filter(raw: np.ndarray, bpp: int) -> np.ndarray:
    """PNG scanlines with filter type 1 (Sub): H x (1 + row bytes) uint8, from H x (row bytes) uint8."""
    h, rb = raw.shape
    out = np.empty((h, rb + 1), dtype=np.uint8)
    out[:, 0] = 1
    out[:, 1:1 + bpp] = raw[:, :bpp]
    np.subtract(raw[:, bpp:], raw[:, :-bpp], out=out[:, 1 + bpp:])
    return out


def up_filter(raw: np.ndarray) -> np.ndarray:
    """PNG scanlines with filter type 2 (Up): H x (1 + row bytes) uint8, from H x (row bytes) uint8."""
    h, rb = raw.shape
    out = np.empty((h, rb + 1), dtype=np.uint8)
    out[:, 0] = 2
    out[0, 1:] = raw[0]
    np.subtract(raw[1:], raw[:-1], out=out[1:, 1:])
    return out


def _zlib_rle(data: np.ndarray) -> bytes:
    co = zlib.compressobj(1, zlib.DEFLATED, 15, 8, zlib.Z_RLE)
    return co.compress(data) + co.flush()


#: above this share of zero byte pairs after filtering, zlib's run-length matching beats Huffman-only coding
_FLAT_SHARE = 0.5


def encode_png(image: np.ndarray, method: str = "auto", row_filter: str = "sub") -> bytes:
    """PNG bytes of uint8 H x W / H x W x 3 (RGB order) or uint16 H x W `image` (module doc).

    method: "huffman" (this module's Huffman-only deflate: fast on noisy images), "rle" (zlib level 1
    with run-length matching: small on flat images such as labels and noise-free renders) or "auto"
    (rle when more than half of the filtered byte pairs, sampled, are zero, else huffman).
    row_filter: "sub" (each byte minus the one a pixel to the left) or "up" (minus the one above).
    """
    img = np.asarray(image)
    if img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3:
        h, w = img.shape[:2]
        colour, depth_bits, bpp = 2, 8, 3
        raw = np.ascontiguousarray(img).reshape(h, w * 3)
    elif img.dtype == np.uint8 and img.ndim == 2:
        h, w = img.shape
        colour, depth_bits, bpp = 0, 8, 1
        raw = np.ascontiguousarray(img)
    elif img.dtype.kind == "u" and img.dtype.itemsize == 2 and img.ndim == 2:
        h, w = img.shape
        colour, depth_bits, bpp = 0, 16, 2
        raw = np.ascontiguousarray(img.astype(">u2", copy=False)).view(np.uint8).reshape(h, w * 2)  # big-endian
    else:
        raise ValueError(f"encode_png: unsupported image {img.dtype} of shape {img.shape}")
    if h == 0 or w == 0:
        raise ValueError(f"encode_png: empty image of shape {img.shape}")
    if row_filter == "sub":
        scan = sub_filter(raw, bpp)
    elif row_filter == "up":
        scan = up_filter(raw)
    else:
        raise ValueError(f"encode_png: row_filter must be 'sub' or 'up', got {row_filter!r}")
    if method == "auto":  # runs of zero bytes: zero byte pairs (a noisy low byte makes them rare)
        flat = scan.reshape(-1)
        sample = flat[:flat.size - (flat.size & 1)].view(np.uint16)[::5]
        method = "rle" if np.count_nonzero(sample) < (1.0 - _FLAT_SHARE) * sample.size else "huffman"
    if method == "huffman":
        idat = deflate_huffman(scan)
    elif method == "rle":
        idat = _zlib_rle(scan)
    else:
        raise ValueError(f"encode_png: method must be 'auto', 'huffman' or 'rle', got {method!r}")
    ihdr = struct.pack(">IIBBBBB", w, h, depth_bits, colour, 0, 0, 0)
    return b"".join((_SIGNATURE, _chunk(b"IHDR", ihdr), _chunk(b"IDAT", idat), _chunk(b"IEND", b"")))


_CL_CODES = canonical_codes(np.full(16, 4))
