#!/usr/bin/env python3
"""The Python mirror of the codec layer, checked against the Rust one.

Run by `processes/arbiter/tests/python_codecs.rs`: reads the messages the Rust codecs
encoded (hex of their `#[repr(C)]` bytes) and the inputs they were made from, decodes the
former with `examples/python/dpdl_wire.py`, encodes the latter with it, and prints both as
JSON for the Rust test to compare (byte for byte, and value for value).

    codec_check.py CASES.json
"""

import ctypes
import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "examples" / "python"))
import dpdl_wire as wire  # noqa: E402


def from_hex(cls, text):
    raw = bytes.fromhex(text)
    assert len(raw) == ctypes.sizeof(cls), f"{cls.type_name()}: {len(raw)} bytes"
    return cls.from_buffer_copy(raw)


def to_hex(msg):
    return bytes(msg).hex()


def refused_or(f):
    try:
        return f()
    except wire.Refused as e:
        return {"refused": str(e)}


def main():
    cases = json.loads(pathlib.Path(sys.argv[1]).read_text())
    table = wire.OperatorTable(cases["table"])
    frame = from_hex(wire.ImageHeader, cases["frame"])

    def decoded_command(text):
        status, op, index = table.decode(from_hex(wire.OperatorCommand, text))
        return {"status": status, "name": op and op["name"], "index": index}

    out = {
        "predicates": to_hex(
            wire.predicate_state(table.hash, cases["probs"], cases["compute_us"], frame)
        ),
        "commands": [
            to_hex(table.encode(c["status"], c["index"], c["epoch"]))
            for c in cases["choices"]
        ],
        "decoded_commands": [refused_or(lambda: decoded_command(t)) for t in cases["commands"]],
        "disturbances": [
            to_hex(
                wire.encode_disturbance(
                    d["id"],
                    teleport=d.get("teleport"),
                    set_drawer_m=d.get("set_drawer_m"),
                    drop=d.get("drop", False),
                )
            )
            for d in cases["disturbance_inputs"]
        ],
        "decoded_disturbances": [
            refused_or(lambda: list(wire.decode_disturbance(from_hex(wire.Disturbance, t))))
            for t in cases["disturbance_bytes"]
        ],
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
