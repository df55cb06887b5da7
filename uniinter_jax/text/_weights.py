"""Weight-file readers shared by the real text encoders (no torch needed)."""
from __future__ import annotations

import json
import os
import struct

import numpy as np

_ST_DTYPES = {"F64": np.float64, "F32": np.float32, "F16": np.float16, "I64": np.int64, "I32": np.int32,
              "I16": np.int16, "I8": np.int8, "U8": np.uint8, "BOOL": np.bool_}


def read_safetensors(path: str | os.PathLike) -> dict[str, np.ndarray]:
  """A .safetensors file -> {name: array} (copies; numpy only).

  The format: an 8-byte little-endian header length N, N bytes of JSON
  {name: {dtype, shape, data_offsets: [begin, end]}} and the raw
  little-endian tensor bytes. BF16 tensors are widened to float32.
  """
  path = os.fspath(path)
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{path}: no such weights file")
  with open(path, "rb") as f:
    (n,) = struct.unpack("<Q", f.read(8))
    header = json.loads(f.read(n))
    data = f.read()
  out = {}
  for name, info in header.items():
    if name == "__metadata__":
      continue
    begin, end = info["data_offsets"]
    raw = data[begin:end]
    shape = tuple(info["shape"])
    if info["dtype"] == "BF16":
      arr = (np.frombuffer(raw, "<u2").astype(np.uint32) << 16).view(np.float32)
    else:
      arr = np.frombuffer(raw, np.dtype(_ST_DTYPES[info["dtype"]]).newbyteorder("<"))
    out[name] = arr.reshape(shape).copy()
  return out
