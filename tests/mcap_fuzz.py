"""Fuzzing of the capture-session reader: hostile header and metadata fields, and bytes.

Run more cases than CI does: ``python tests/mcap_fuzz.py --cases 100000 --seed 7``.
Each case builds a small two-camera session (valid CRCs) with one field set to a hostile
value, or mutates the bytes of a valid file, then reads it as ``pdbv ingest`` does:
:func:`ingest.read_session`, every image decoded, and the summary stored as JSON. A case
passes when that works or raises an :class:`ingest.SessionError`; another exception, or a
case slower than ``--hang-seconds``, is a bug.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from pdbv.ingest import SessionError, read_session  # noqa: E402

CAMERAS = ("c0", "c1")
WIDTH, HEIGHT = 8, 6
HOSTILE_NUMBERS = [float("nan"), float("inf"), -float("inf"), 1e-320, -1.0, 0.0, 1e308, 2.0 ** 63, -2.0 ** 63,
                   3.4e38, 1e-9]
HOSTILE_TEXT = ["", "nan", "inf", "-inf", "1e-320", "0", "-1", "1e400", "9" * 400, "[[0,0,0],[1,1]]", "[[0,0,0]]",
                "{", "[[nan,0,0],[1,1,1]]", "[[1,1,1],[0,0,0]]", '"x"', "null", "[" * 5000, "1_0", "\x00", "é",
                "[[0,0,0],[1,1,1]]", "30", "2e9", "18446744073709551616", "-9223372036854775809"]
HOSTILE_TIMES = [2 ** 63, 2 ** 64 - 1, 2 ** 63 - 1, 0, 1]
IMAGE_FORMATS = (("c0", "png", lambda **kw: _png(**kw)), ("c1", "jpeg", lambda **kw: _jpeg(**kw)))
META_KEYS = ("frame_rate", "capture_volume", "background_until_ns", "units", "up_axis", "subject", "rig")


def _png(width: int = WIDTH, height: int = HEIGHT, value: int = 0) -> bytes:
    import cv2

    return cv2.imencode(".png", np.full((height, width, 3), value, np.uint8))[1].tobytes()


def _jpeg(width: int = WIDTH, height: int = HEIGHT, value: int = 0) -> bytes:
    import cv2

    return cv2.imencode(".jpg", np.full((height, width, 3), value, np.uint8))[1].tobytes()


def base_case() -> dict:
    """A valid session as plain fields: every field a fuzz case may set to a hostile value."""
    return {
        "metadata": {"frame_rate": "30", "subject": "fuzz", "rig": "fuzz", "units": "m",
                     "capture_volume": "[[-1,-1,0],[1,1,2]]"},
        "cameras": {c: {"K": [5.0, 0, 4, 0, 5, 3, 0, 0, 1], "D": [0.0] * 5, "R": [], "P": [], "width": WIDTH,
                        "height": HEIGHT, "distortion_model": "plumb_bob", "translation": [float(i), 0.0, 2.0],
                        "rotation": [0.0, 0.0, 0.0, 1.0]} for i, c in enumerate(CAMERAS)},
        # Camera c0 records PNG, c1 JPEG: both decoders meet the mutations.
        "background": {c: [(k, fmt, encode()) for k in range(2)] for c, fmt, encode in IMAGE_FORMATS},
        "images": {c: [(1_000_000 + k * 33_333_333, fmt, encode(value=40 * k)) for k in range(3)]
                   for c, fmt, encode in IMAGE_FORMATS},
    }


def build(case: dict, shuffle: random.Random | None = None) -> bytes:
    """The MCAP bytes of a case: in log-time order, or in an order ``shuffle`` draws (as other
    recorders may write; the reader accepts any order)."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from mcap_protobuf.writer import Writer

    messages = []
    for name, cam in case["cameras"].items():
        t, q = cam["translation"], cam["rotation"]
        messages.append(("/tf", FrameTransform(parent_frame_id="rig", child_frame_id=name,
                                               translation=Vector3(x=t[0], y=t[1], z=t[2]),
                                               rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])), 0))
        messages.append((f"/cameras/{name}/calibration", CameraCalibration(
            frame_id=name, width=cam["width"], height=cam["height"], distortion_model=cam["distortion_model"],
            D=cam["D"], K=cam["K"], R=cam["R"], P=cam["P"]), 0))
    for topic_kind, key in (("background", "background"), ("image", "images")):
        for name, frames in case[key].items():
            for log_time, fmt, data in frames:
                messages.append((f"/cameras/{name}/{topic_kind}", CompressedImage(format=fmt, data=data), log_time))
    if shuffle is None:
        messages.sort(key=lambda m: m[2])
    else:
        shuffle.shuffle(messages)
    out = io.BytesIO()
    with Writer(out) as writer:
        writer.add_metadata("pdbv.session", dict(case["metadata"]))
        for topic, message, log_time in messages:
            writer.write_message(topic, message, log_time=log_time, publish_time=log_time)
    return out.getvalue()


def mutate_fields(case: dict, rng: random.Random) -> None:
    """Set one header, calibration, pose, time or image field to a hostile value."""
    cam = case["cameras"][rng.choice(CAMERAS)]
    kind = rng.randrange(8)
    if kind == 0:
        key = rng.choice(META_KEYS)
        case["metadata"][key] = rng.choice(HOSTILE_TEXT + [repr(v) for v in HOSTILE_NUMBERS])
    elif kind == 1:
        if cam["K"]:
            cam["K"][rng.randrange(len(cam["K"]))] = rng.choice(HOSTILE_NUMBERS)
    elif kind == 2:
        field = rng.choice(["D", "R", "P", "K"])
        cam[field] = [rng.choice(HOSTILE_NUMBERS) for _ in range(rng.choice([0, 1, 4, 5, 8, 9, 12, 14]))]
    elif kind == 3:
        cam[rng.choice(["width", "height"])] = rng.choice([0, 1, 2 ** 31 - 1, 2 ** 32 - 1, 65535, WIDTH + 1])
    elif kind == 4:
        cam["distortion_model"] = rng.choice(["", "fisheye", "plumb_bob", "rational_polynomial", "x" * 3000])
        cam["D"] = [0.0] * rng.choice([0, 5, 8, 3])
    elif kind == 5:
        target = rng.choice(["translation", "rotation"])
        cam[target][rng.randrange(len(cam[target]))] = rng.choice(HOSTILE_NUMBERS)
        if rng.random() < 0.3:
            cam["rotation"] = [0.0, 0.0, 0.0, 0.0]
    elif kind == 6:
        frames = case[rng.choice(["images", "background"])][rng.choice(CAMERAS)]
        k = rng.randrange(len(frames))
        frames[k] = (rng.choice(HOSTILE_TIMES + [frames[0][0]]), *frames[k][1:])
    else:
        _mutate_image(case, rng)


def _mutate_image(case: dict, rng: random.Random) -> None:
    """Cut, flip or replace one image's bytes, or give it a hostile format."""
    frames = case["images"][rng.choice(CAMERAS)]
    k = rng.randrange(len(frames))
    log_time, fmt, data = frames[k]
    choice = rng.randrange(6)
    if choice == 0:
        data = data[: rng.randrange(len(data))]
    elif choice == 1:
        b = bytearray(data)
        for _ in range(rng.randint(1, 6)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        data = bytes(b)
    elif choice == 2:
        data = _png(WIDTH + 3, HEIGHT)
    elif choice == 3:  # a PNG header that declares a huge image
        data = data[:16] + (2 ** 31 - 1).to_bytes(4, "big") + (2 ** 31 - 1).to_bytes(4, "big") + data[24:]
    elif choice == 4:
        fmt = rng.choice(["jpeg", "bmp", "PNG", "", "x" * 3000])
    else:
        data = b"\xff\xd8" + bytes(rng.randrange(256) for _ in range(40))
        fmt = "jpeg"
    frames[k] = (log_time, fmt, data)


def mutate_bytes(data: bytes, rng: random.Random) -> bytes:
    b = bytearray(data)
    kind = rng.randrange(3)
    if kind == 0:
        for _ in range(rng.randint(1, 8)):
            b[rng.randrange(len(b))] = rng.randrange(256)
    elif kind == 1:
        b = b[: rng.randrange(len(b))]
    else:
        p = rng.randrange(len(b))
        b[p:p] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
    return bytes(b)


def run_case(data: bytes) -> str:
    """Read one session as ingest does; 'ok' or 'error', raise on anything untyped."""
    try:
        session = read_session(data, source="fuzz.mcap")
        session.check_images()
        json.dumps(session.summary(), allow_nan=False)
        _ = session.capture_volume, session.frame_rate
    except SessionError as exc:
        assert str(exc).startswith("fuzz.mcap"), str(exc)
        return "error"
    return "ok"


def fuzz(cases: int, seed: int, hang_seconds: float = 2.0) -> dict:
    rng = random.Random(seed)
    valid = build(base_case())
    counts = {"ok": 0, "error": 0, "untyped": 0, "hangs": 0, "slowest_s": 0.0}
    failures = []
    for i in range(cases):
        if rng.random() < 0.75:
            case = base_case()
            for _ in range(rng.randint(1, 2)):
                mutate_fields(case, rng)
            try:
                data = build(case)
            except (ValueError, TypeError, OverflowError):
                continue  # the writer itself refused the value: nothing to read
        else:
            data = mutate_bytes(valid, rng)
        t0 = time.perf_counter()
        try:
            counts[run_case(data)] += 1
        except Exception as exc:  # the bug this fuzzer looks for
            counts["untyped"] += 1
            failures.append(f"case {i}: {type(exc).__name__}: {str(exc)[:200]}")
        elapsed = time.perf_counter() - t0
        counts["slowest_s"] = max(counts["slowest_s"], elapsed)
        counts["hangs"] += elapsed > hang_seconds
    counts["failures"] = failures[:20]
    return counts


@contextlib.contextmanager
def _quiet_native_stderr():
    saved = os.dup(2)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hang-seconds", type=float, default=2.0, help="A case slower than this counts as a hang.")
    args = parser.parse_args()
    t0 = time.perf_counter()
    with _quiet_native_stderr():  # libpng and OpenCV print a line for every broken image
        counts = fuzz(args.cases, args.seed, args.hang_seconds)
    print(f"{args.cases} cases in {time.perf_counter() - t0:.1f} s: {counts['ok']} read, {counts['error']} typed "
          f"errors, {counts['untyped']} untyped exceptions, {counts['hangs']} hangs "
          f"(slowest case {counts['slowest_s']:.3f} s)")
    for line in counts["failures"]:
        print("  " + line)
    sys.exit(1 if counts["untyped"] or counts["hangs"] else 0)


if __name__ == "__main__":
    main()
