"""Run logs: TensorBoard event files (a dependency-free writer), JSON lines, a progress line.

No tensorflow / tensorboardX is installed, so `EventWriter` writes the TFRecord event format
itself: records of [uint64 length][masked crc32c of length][Event protobuf][masked crc32c],
with the Event / Summary protobufs (scalars as `simple_value`) encoded by hand. TensorBoard
reads these files.
"""
from __future__ import annotations

import json
import os
import socket
import struct
import sys
import time

try:  # C implementation when available (orbax depends on it), else pure python.
  import google_crc32c as _gcrc

  def _crc32c(data: bytes) -> int:
    return _gcrc.value(data)
except ImportError:  # pragma: no cover
  _TABLE = []
  for _i in range(256):
    _c = _i
    for _ in range(8):
      _c = (_c >> 1) ^ 0x82F63B78 if _c & 1 else _c >> 1
    _TABLE.append(_c)

  def _crc32c(data: bytes) -> int:
    c = 0xFFFFFFFF
    for b in data:
      c = _TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def _masked_crc(data: bytes) -> int:
  c = _crc32c(data)
  return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _varint(n: int) -> bytes:
  out = bytearray()
  while True:
    b = n & 0x7F
    n >>= 7
    if n:
      out.append(b | 0x80)
    else:
      out.append(b)
      return bytes(out)


def _field_bytes(num: int, data: bytes) -> bytes:
  return _varint((num << 3) | 2) + _varint(len(data)) + data


def _event(wall_time: float, step: int, *, file_version: str | None = None, scalars: dict | None = None) -> bytes:
  out = struct.pack("<Bd", (1 << 3) | 1, wall_time)  # double wall_time = 1
  out += _varint((2 << 3) | 0) + _varint(int(step) & 0xFFFFFFFFFFFFFFFF)  # int64 step = 2
  if file_version is not None:
    out += _field_bytes(3, file_version.encode())
  if scalars:
    values = b""
    for tag, v in scalars.items():
      value = _field_bytes(1, str(tag).encode()) + struct.pack("<Bf", (2 << 3) | 5, float(v))
      values += _field_bytes(1, value)
    out += _field_bytes(5, values)  # Summary summary = 5
  return out


def read_events(path: str) -> list[tuple[int, dict]]:
  """Parses an event file written by `EventWriter` -> [(step, {tag: value})] (checks CRCs)."""
  out = []
  with open(path, "rb") as f:
    data = f.read()
  pos = 0
  while pos < len(data):
    (n,) = struct.unpack("<Q", data[pos:pos + 8])
    if struct.unpack("<I", data[pos + 8:pos + 12])[0] != _masked_crc(data[pos:pos + 8]):
      raise ValueError(f"{path}: bad length crc at {pos}")
    rec = data[pos + 12:pos + 12 + n]
    if struct.unpack("<I", data[pos + 12 + n:pos + 16 + n])[0] != _masked_crc(rec):
      raise ValueError(f"{path}: bad data crc at {pos}")
    pos += 16 + n
    out.append(_parse_event(rec))
  return out


def _read_varint(b: bytes, i: int):
  shift = n = 0
  while True:
    c = b[i]
    i += 1
    n |= (c & 0x7F) << shift
    shift += 7
    if not c & 0x80:
      return n, i


def _parse_fields(b: bytes):
  i = 0
  while i < len(b):
    key, i = _read_varint(b, i)
    num, wt = key >> 3, key & 7
    if wt == 0:
      v, i = _read_varint(b, i)
    elif wt == 1:
      v, i = b[i:i + 8], i + 8
    elif wt == 5:
      v, i = b[i:i + 4], i + 4
    elif wt == 2:
      n, i = _read_varint(b, i)
      v, i = b[i:i + n], i + n
    else:
      raise ValueError(f"unsupported wire type {wt}")
    yield num, wt, v


def _parse_event(rec: bytes) -> tuple[int, dict]:
  step, scalars = 0, {}
  for num, _, v in _parse_fields(rec):
    if num == 2:
      step = v
    elif num == 5:
      for n2, _, val in _parse_fields(v):
        if n2 != 1:
          continue
        tag, x = None, None
        for n3, _, f in _parse_fields(val):
          if n3 == 1:
            tag = f.decode()
          elif n3 == 2:
            x = struct.unpack("<f", f)[0]
        if tag is not None and x is not None:
          scalars[tag] = x
  return step, scalars


class EventWriter:
  """Appends scalar summaries to `logdir/events.out.tfevents.<time>.<host>`."""

  def __init__(self, logdir: str):
    os.makedirs(logdir, exist_ok=True)
    self.path = os.path.join(logdir, f"events.out.tfevents.{int(time.time())}.{socket.gethostname()}.{os.getpid()}")
    self._f = open(self.path, "ab")
    self._write(_event(time.time(), 0, file_version="brain.Event:2"))

  def _write(self, rec: bytes) -> None:
    header = struct.pack("<Q", len(rec))
    self._f.write(header + struct.pack("<I", _masked_crc(header)) + rec + struct.pack("<I", _masked_crc(rec)))

  def scalars(self, step: int, values: dict) -> None:
    self._write(_event(time.time(), step, scalars=values))
    self._f.flush()

  def close(self) -> None:
    self._f.close()


class MetricsLogger:
  """TensorBoard scalars + `metrics.jsonl` in the workdir (process 0 only writes)."""

  def __init__(self, workdir: str, enabled: bool = True):
    self.enabled = enabled
    if enabled:
      self.tb = EventWriter(os.path.join(workdir, "tensorboard"))
      self._jsonl = open(os.path.join(workdir, "metrics.jsonl"), "a")

  def write(self, step: int, values: dict) -> None:
    if not self.enabled:
      return
    values = {k: float(v) for k, v in values.items()}
    self.tb.scalars(step, values)
    self._jsonl.write(json.dumps({"step": int(step), **values}) + "\n")
    self._jsonl.flush()

  def close(self) -> None:
    if self.enabled:
      self.tb.close()
      self._jsonl.close()


class Progress:
  """A one-line progress bar: step/total, loss, steps/s, ETA (redrawn on a tty, else printed)."""

  def __init__(self, total: int, start: int = 0, enabled: bool = True, stream=None):
    self.total, self.start, self.enabled = int(total), int(start), enabled
    self.stream = stream or sys.stdout
    self.t0 = time.perf_counter()
    self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

  def update(self, step: int, loss: float, steps_per_s: float) -> None:
    if not self.enabled:
      return
    frac = step / max(self.total, 1)
    bar = "#" * int(20 * frac) + "-" * (20 - int(20 * frac))
    eta = (self.total - step) / steps_per_s if steps_per_s > 0 else float("inf")
    eta_s = "?" if eta == float("inf") else time.strftime("%H:%M:%S", time.gmtime(eta))
    line = f"[{bar}] {step}/{self.total} loss {loss:.4g} {steps_per_s:.2f} steps/s ETA {eta_s}"
    if self.tty:
      self.stream.write("\r" + line)
    else:
      self.stream.write(line + "\n")
    self.stream.flush()

  def close(self) -> None:
    if self.enabled and self.tty:
      self.stream.write("\n")
      self.stream.flush()


RESUMES_FILE = "resumes.jsonl"  # one JSON line per resume of a run (the trainer writes it)


def append_resume(workdir: str, row: dict) -> None:
  """Appends one resume record (the trainer's: 'step' resumed from, 'to_step', 'time' in UTC,
  'process_count', 'device_count') to <workdir>/resumes.jsonl."""
  with open(os.path.join(workdir, RESUMES_FILE), "a") as f:
    f.write(json.dumps(row) + "\n")


def read_resumes(workdir: str) -> list[dict]:
  """The resume records of <workdir>/resumes.jsonl, oldest first ([] when the run never resumed)."""
  path = os.path.join(workdir, RESUMES_FILE)
  if not os.path.isfile(path):
    return []
  with open(path) as f:
    return [json.loads(line) for line in f if line.strip()]
