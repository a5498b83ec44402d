"""The vectorised PNG encoder of the synthetic writer: lossless read-back, valid zlib streams, Huffman codes."""
from __future__ import annotations

import zlib

import cv2
import numpy as np
import pytest

from mvss_geo.synth.png import (canonical_codes, deflate_huffman, encode_png, huffman_lengths, sub_filter,
                                up_filter)

RNG = np.random.default_rng(0)


def _images():
    yield "noisy rgb", RNG.integers(0, 256, (48, 64, 3)).astype(np.uint8)
    yield "flat rgb", np.full((48, 64, 3), 77, np.uint8)
    yield "few values", RNG.integers(0, 3, (7, 5, 3)).astype(np.uint8)
    yield "1x1 rgb", np.array([[[1, 2, 3]]], np.uint8)
    yield "grey", RNG.integers(0, 256, (5, 7)).astype(np.uint8)
    yield "labels", np.repeat(np.arange(6, dtype=np.uint8), 8)[None, :].repeat(48, axis=0)
    yield "depth", (RNG.normal(800, 3, (48, 64))).astype(np.uint16)
    yield "depth full range", RNG.integers(0, 65536, (3, 3)).astype(np.uint16)


@pytest.mark.parametrize("method", ["auto", "huffman", "rle"])
@pytest.mark.parametrize("row_filter", ["sub", "up"])
def test_encode_png_reads_back_identically(method, row_filter):
    for name, img in _images():
        data = encode_png(img, method, row_filter)
        back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert back is not None, name
        if img.ndim == 3:
            back = back[..., ::-1]  # OpenCV decodes to BGR
        assert back.dtype == img.dtype and np.array_equal(back, img), name
    # 16-bit input in PNG (big-endian) byte order gives the same file
    depth = RNG.integers(0, 65536, (6, 9)).astype(np.uint16)
    assert encode_png(depth.astype(">u2"), method, row_filter) == encode_png(depth, method, row_filter)


def test_huffman_stream_is_valid_zlib_and_deterministic():
    img = np.clip(RNG.normal(128, 6, (48, 64 * 3)), 0, 255).astype(np.uint8)
    scan = sub_filter(img, 3)
    stream = deflate_huffman(scan)
    assert zlib.decompress(stream) == scan.tobytes()
    assert deflate_huffman(scan) == stream
    assert zlib.decompress(deflate_huffman(up_filter(img))) == up_filter(img).tobytes()
    # entropy coding of the filtered noise: well under the raw size, close to zlib's Huffman-only strategy
    co = zlib.compressobj(1, zlib.DEFLATED, 15, 9, zlib.Z_HUFFMAN_ONLY)
    ref = co.compress(scan.tobytes()) + co.flush()
    assert len(stream) < 0.8 * scan.size and len(stream) < 1.05 * len(ref)
    for n in (1, 2, 3, 5):  # odd lengths, a single symbol
        data = np.arange(n, dtype=np.uint8)
        assert zlib.decompress(deflate_huffman(data)) == data.tobytes()


def test_huffman_lengths_are_complete_and_limited():
    fib = [1, 1]
    while len(fib) < 40:
        fib.append(fib[-1] + fib[-2])
    for freq in (np.array(fib + [0] * 10), np.ones(257, np.int64), np.array([5, 0, 0, 1]), RNG.integers(0, 1000, 257)):
        lengths = huffman_lengths(freq)
        used = freq > 0
        assert (lengths[used] >= 1).all() and (lengths[~used] == 0).all() and lengths.max() <= 15
        if used.sum() > 1:
            assert sum(2.0 ** -int(x) for x in lengths[used]) == 1.0  # complete prefix code
        codes = canonical_codes(lengths)
        words = {(int(c), int(x)) for c, x in zip(codes[used], lengths[used])}
        assert len(words) == used.sum()


def test_auto_picks_run_length_coding_for_flat_images():
    flat = np.zeros((48, 64, 3), np.uint8)
    flat[10:30, 20:40] = (200, 10, 10)
    assert len(encode_png(flat, "auto")) == len(encode_png(flat, "rle")) < len(encode_png(flat, "huffman"))
    noisy = RNG.integers(0, 256, (48, 64, 3)).astype(np.uint8)
    assert encode_png(noisy, "auto") == encode_png(noisy, "huffman")
    with pytest.raises(ValueError):
        encode_png(np.zeros((4, 4), np.float32))
