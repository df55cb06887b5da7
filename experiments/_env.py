"""What an entry point's process starts with: `python -m experiments._env` prints, as JSON, the
XLA flags and glibc tunables the package set (`experiments._xla`, `experiments._glibc`), the pid
and whether the process was re-executed (tests/test_xla_defaults.py)."""
import json
import os

from experiments import _glibc

if __name__ == "__main__":
  print(json.dumps({"XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
                    "GLIBC_TUNABLES": os.environ.get("GLIBC_TUNABLES", ""), "pid": os.getpid(),
                    "reexecuted": os.environ.get(_glibc.REEXEC_MARK) == "1", "thp_mode": _glibc.thp_mode()}))
