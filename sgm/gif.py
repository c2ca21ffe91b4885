"""Animated GIFs whose structure says nothing about the motion's source: every frame kept, one size.

Pillow's GIF writer merges identical consecutive frames into one longer frame, so a motion that
stands still (more often a model's sample than a real motion) has fewer frames; and the bytes a
frame takes grow with how much of the picture changes, so clips of different methods had
different sizes (72-90 KB for ground truth, 38-59 KB for models on one study). A rater with the
browser's developer tools could tell them apart. Here:

- :func:`write_gif` writes every frame (each after the first as the rectangle that changed
  since the previous one, at least one pixel), all with the same delay and disposal;
- :func:`pad_to_one_size` gives every clip of a study the same byte length, with an application
  extension of zero bytes before the trailer (decoders skip unknown application extensions).

Frames are encoded one by one with Pillow's own LZW encoder; only the container is ours.
"""

from __future__ import annotations

import io
import struct
from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image

TRAILER = b";"
LOOP_FOREVER = b"\x21\xff\x0bNETSCAPE2.0\x03\x01\x00\x00\x00"
PAD_ID = b"SGMCLIP0PAD"  # 8-byte application identifier + 3-byte code
#: the smallest padding extension: introducer, label, size, identifier, terminator
PAD_MIN = 3 + len(PAD_ID) + 1


def _skip_sub_blocks(data: bytes, i: int) -> int:
    """Index after the data sub-blocks starting at ``i`` (their 0-length terminator included)."""
    while data[i]:
        i += data[i] + 1
    return i + 1


def _parse_single(data: bytes) -> tuple[bytes, bytes, bytes]:
    """(logical screen descriptor, global colour table, image block) of a one-frame GIF."""
    if data[:6] not in (b"GIF87a", b"GIF89a"):
        raise ValueError("not a GIF")
    lsd = data[6:13]
    gct_len = 3 << ((lsd[4] & 7) + 1) if lsd[4] & 0x80 else 0
    i = 13 + gct_len
    gct = data[13:i]
    while data[i] == 0x21:  # extensions Pillow may add: skipped (ours are written below)
        i = _skip_sub_blocks(data, i + 2)
    if data[i] != 0x2C:
        raise ValueError("no image in the GIF Pillow wrote")
    start = i
    packed = data[i + 9]
    i += 10 + (3 << ((packed & 7) + 1) if packed & 0x80 else 0)
    i = _skip_sub_blocks(data, i + 1)  # the LZW minimum code size, then the data
    return lsd, gct, data[start:i]


def _encode(frame: Image.Image) -> tuple[bytes, bytes, bytes]:
    buf = io.BytesIO()
    frame.save(buf, format="GIF", optimize=False)
    return _parse_single(buf.getvalue())


def _changed_box(prev: np.ndarray, cur: np.ndarray) -> tuple[int, int, int, int]:
    """(left, top, right, bottom) of the pixels that differ; one pixel when none do."""
    diff = prev != cur
    if not diff.any():
        return 0, 0, 1, 1
    rows, cols = np.flatnonzero(diff.any(1)), np.flatnonzero(diff.any(0))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def _image_block(block: bytes, gct: bytes, ref_gct: bytes, left: int, top: int) -> bytes:
    """The image block placed at (left, top), with its own colour table if it differs from ours."""
    desc = bytearray(block[:10])
    desc[1:5] = struct.pack("<HH", left, top)
    rest = block[10:]
    if gct != ref_gct and not desc[9] & 0x80:  # Pillow chose another palette: keep it as local
        size_bits = max(0, len(gct).bit_length() - 3)
        desc[9] = (desc[9] & 0x40) | 0x80 | (size_bits & 7)
        rest = gct + rest
    return bytes(desc) + rest


def write_gif(frames: Sequence[Image.Image], path: str | Path, duration_ms: int) -> Path:
    """An endlessly looping GIF of ``frames`` (P images, one palette) shown ``duration_ms`` each.

    Every frame is written, also when it repeats the previous one, so every clip of the same
    length has the same number of frames and the same timing, whatever it shows.
    """
    if not frames:
        raise ValueError("write_gif: no frames")
    delay = max(1, round(duration_ms / 10))  # GIF delays are in hundredths of a second
    gce = b"\x21\xf9\x04\x04" + struct.pack("<H", delay) + b"\x00\x00"  # disposal 1: keep
    lsd, gct, block = _encode(frames[0])
    out = [b"GIF89a", lsd, gct, LOOP_FOREVER, gce, block]
    prev = np.asarray(frames[0])
    for frame in frames[1:]:
        cur = np.asarray(frame)
        box = _changed_box(prev, cur)
        _, f_gct, f_block = _encode(frame.crop(box))
        out += [gce, _image_block(f_block, f_gct, gct, box[0], box[1])]
        prev = cur
    out.append(TRAILER)
    from sgm.atomic import write_bytes

    return write_bytes(path, b"".join(out))


def padding(n: int) -> bytes:
    """An application extension of exactly ``n`` bytes (``n >= PAD_MIN + 2`` or ``n == PAD_MIN``)."""
    if n < PAD_MIN or n == PAD_MIN + 1:
        raise ValueError(f"a GIF padding extension takes {PAD_MIN} or at least {PAD_MIN + 2} bytes, not {n}")
    blocks, left = [], n - PAD_MIN
    while left:
        size = min(256, left)  # a sub-block: its length byte and up to 255 bytes
        if left - size == 1:
            size -= 1  # never leave a remainder of one byte (a sub-block needs two)
        blocks.append(bytes([size - 1]) + bytes(size - 1))
        left -= size
    return b"\x21\xff" + bytes([len(PAD_ID)]) + PAD_ID + b"".join(blocks) + b"\x00"


def pad_to_one_size(paths: Sequence[str | Path]) -> int:
    """Pad every GIF in ``paths`` to the same byte length (the largest plus a margin); returns it."""
    files = [Path(p) for p in paths]
    data = [f.read_bytes() for f in files]
    if not data:
        return 0
    for f, d in zip(files, data):
        if not d.endswith(TRAILER) or d[:6] not in (b"GIF87a", b"GIF89a"):
            raise ValueError(f"{f}: not a complete GIF (no trailer): cannot pad it")
    target = max(len(d) for d in data) + PAD_MIN + 2
    from sgm.atomic import write_bytes

    for f, d in zip(files, data):
        write_bytes(f, d[:-1] + padding(target - len(d)) + TRAILER)
    return target
