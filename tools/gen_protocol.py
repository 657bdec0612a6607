#!/usr/bin/env python3
"""Generate the firmware's C headers, the host's Python module and PROTOCOL.md's layouts from protocol/."""
from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCHEMA = ROOT / "protocol" / "seagr.toml"
CULTURES = ROOT / "protocol" / "cultures.toml"
C_HEADER = ROOT / "firmware" / "arduino" / "lib" / "seagr" / "seagr_protocol.h"
C_CULTURES = ROOT / "firmware" / "arduino" / "lib" / "seagr" / "seagr_cultures.h"
PY_MODULE = ROOT / "host" / "seagr" / "_protocol.py"
PROTOCOL_MD = ROOT / "protocol" / "PROTOCOL.md"
MD_BEGIN = "<!-- BEGIN GENERATED: tools/gen_protocol.py -->"
MD_END = "<!-- END GENERATED -->"

TYPES = {  # type -> (bytes, C type, struct code)
    "u8": (1, "uint8_t", "B"),
    "u16": (2, "uint16_t", "H"),
    "u32": (4, "uint32_t", "I"),
    "i16": (2, "int16_t", "h"),
}
CONFIG_TYPES = {"u8": (0, 255), "u16": (0, 32767), "i8": (-128, 127)}  # a config value travels as i16
CONFIG_C_TYPES = {"u8": "uint8_t", "u16": "uint16_t", "i8": "int8_t"}
CONFIG_C_KIND = {"u8": "SEAGR_CFG_U8", "u16": "SEAGR_CFG_U16", "i8": "SEAGR_CFG_I8"}
DIRECTIONS = ("firmware", "host", "both")


class SchemaError(Exception):
    """The protocol definition is inconsistent."""


def load(schema_path: Path = SCHEMA, cultures_path: Path = CULTURES) -> dict:
    """Read both TOML files, validate them and return one model with the schema hash."""
    with open(schema_path, "rb") as f:
        schema = tomllib.load(f)
    with open(cultures_path, "rb") as f:
        cultures = tomllib.load(f)
    canonical = json.dumps({"schema": schema, "cultures": cultures}, sort_keys=True,
                           ensure_ascii=False, separators=(",", ":")).encode()
    config = schema["config"]
    enums = [split_row_flags(e) for e in schema["enum"]]
    enums.append({"name": "config_key",
                  "doc": "CONFIG_GET / CONFIG_SET keys (the [[config]] entries). Servo keys take the servo's index; others index 0.",
                  "values": [[c["name"], c["id"], config_doc(c)] for c in config]})
    model = {
        "frame": schema["frame"],
        "timing": schema["timing"],
        "q15": schema["q15"],
        "limits": schema["limits"],
        "pins": schema["pins"],
        "eeprom": schema["eeprom"],
        "event_detail": schema["event_detail"],
        "config": config,
        "config_layout": layout_id(config),
        "enums": enums,
        "messages": schema["message"],
        "cultures": cultures["culture"],
        "welcome_back": cultures.get("welcome_back", {}),
        "reply_defaults": cultures.get("reply_defaults", {}),
        "second_phrase": cultures.get("second_phrase", {}),
        "hash": int.from_bytes(hashlib.sha256(canonical).digest()[:4], "big"),
    }
    validate(model)
    return model


def split_row_flags(enum: dict) -> dict:
    """An enum with its rows as [name, value, doc]; the gesture enum's fourth element ({greet = true/false},
    whether GREET may name the gesture) becomes its "greet" list of names."""
    if enum["name"] != "gesture":
        return enum
    rows, greet = [], []
    for row in enum["values"]:
        if len(row) != 4 or not isinstance(row[3], dict) or set(row[3]) != {"greet"} or not isinstance(row[3]["greet"], bool):
            raise SchemaError(f"enum gesture: row {row[:1]} needs a fourth element {{greet = true}} or {{greet = false}}")
        rows.append(row[:3])
        if row[3]["greet"]:
            greet.append(row[0])
    return {**enum, "values": rows, "greet": greet}


def contiguous(enum: dict) -> bool:
    """True when an enum's values are 0, 1, ... n-1 in order (a table can be indexed by them)."""
    return [v[1] for v in enum["values"]] == list(range(len(enum["values"])))


def config_doc(c: dict) -> str:
    """One config key's description with its default and range."""
    unit = f" {c['unit']}" if c["unit"] else ""
    return f"{c['doc']} (default {c['default']}{unit}, {c['min']}..{c['max']})"


def servo_defaults(c: dict, count: int) -> list[int]:
    """A per-servo key's default for every servo channel."""
    d = c["default"]
    return list(d) if isinstance(d, list) else [d] * count


def layout_id(config: list[dict]) -> int:
    """The EEPROM layout id of a key set: a hash of every key's name, id, type and servo index."""
    layout = json.dumps([[c["name"], c["id"], c["type"], bool(c.get("per_servo"))] for c in config],
                        separators=(",", ":")).encode()
    return int.from_bytes(hashlib.sha256(layout).digest()[:2], "big")


def image_order(config: list[dict], servos: int) -> list[tuple[int, int]]:
    """(key id, servo) of each value in an image's data, in order: keys in id order, each run of
    per-servo keys servo by servo (as seagr_config.c's walk)."""
    order: list[tuple[int, int]] = []
    i = 0
    while i < len(config):
        if not config[i].get("per_servo"):
            order.append((config[i]["id"], 0))
            i += 1
            continue
        j = i
        while j < len(config) and config[j].get("per_servo"):
            j += 1
        order.extend((c["id"], s) for s in range(servos) for c in config[i:j])
        i = j
    return order


def former_layouts(config: list[dict]) -> list[int]:
    """The layout ids a key set has had: each renamed key under one of its former names ("was"), or
    its name now; the layout of the names now comes last."""
    choices = [[c["name"], *c.get("was", [])] for c in config]
    ids = [layout_id([{**c, "name": n} for c, n in zip(config, names)]) for names in itertools.product(*choices)]
    return ids[:0:-1] + ids[:1]


def readable_layouts(model: dict) -> list[tuple[int, int]]:
    """(layout id, data bytes) of every key set this firmware can decode over its defaults: each run of
    the first n keys (n = 1 .. all) whose image data is a prefix of this one's (an older firmware
    that had only those keys), under its names now or a renamed key's former name (the image the
    firmware before the rename saved); the last is this layout."""
    servos = len(enum_values(model, "servo"))
    cfg = model["config"]
    full = image_order(cfg, servos)
    out = []
    for n in range(1, len(cfg) + 1):
        part = image_order(cfg[:n], servos)
        if full[:len(part)] == part:
            width = {c["id"]: (2 if c["type"] == "u16" else 1) for c in cfg}
            out.extend((lid, sum(width[k] for k, _ in part)) for lid in former_layouts(cfg[:n]))
    return out


def config_data_bytes(model: dict) -> int:
    """Bytes of configuration data in an EEPROM image."""
    servos = len(enum_values(model, "servo"))
    return sum((2 if c["type"] == "u16" else 1) * (servos if c.get("per_servo") else 1) for c in model["config"])


def pin_port(pin: int) -> tuple[str, int]:
    """An Uno digital pin's AVR port letter and bit (D0-D7: PORTD, D8-D13: PORTB)."""
    return ("D", pin) if pin < 8 else ("B", pin - 8)


def enum_model(model: dict, name: str) -> dict:
    """One enum's definition."""
    return next(e for e in model["enums"] if e["name"] == name)


def enum_values(model: dict, name: str) -> list:
    """The [name, value, doc] rows of one enum."""
    return enum_model(model, name)["values"]


def cls_name(name: str) -> str:
    """snake_case -> CamelCase."""
    return "".join(p.capitalize() for p in name.split("_"))


def field_type(ftype: str) -> str:
    """The wire type of a field type ("enum:x" is a u8)."""
    return "u8" if ftype.startswith("enum:") else ftype


def validate(model: dict) -> None:
    """Refuse a definition that the generated code could not represent faithfully."""
    frame = model["frame"]
    raw_max = frame["header_bytes"] + frame["max_payload_bytes"] + frame["crc_bytes"]
    if raw_max + 1 + 1 > frame["max_wire_bytes"] or raw_max > 253:
        raise SchemaError("max_payload_bytes does not fit max_wire_bytes after COBS and delimiter")
    enums = {}
    for enum in model["enums"]:
        if any(len(v) != 3 for v in enum["values"]):
            raise SchemaError(f"enum {enum['name']}: rows are [name, value, doc]")
        values = [v[1] for v in enum["values"]]
        names = [v[0] for v in enum["values"]]
        if len(set(values)) != len(values) or len(set(names)) != len(names):
            raise SchemaError(f"enum {enum['name']}: duplicate names or values")
        if not all(0 <= v <= 255 for v in values):
            raise SchemaError(f"enum {enum['name']}: values must fit a u8")
        enums[enum["name"]] = set(names)
    ids, names = set(), set()
    for msg in model["messages"]:
        if msg["id"] in ids or msg["name"] in names or not 0 < msg["id"] < 256:
            raise SchemaError(f"message {msg['name']}: duplicate or invalid id/name")
        ids.add(msg["id"])
        names.add(msg["name"])
        if msg["from"] not in DIRECTIONS:
            raise SchemaError(f"message {msg['name']}: from must be one of {DIRECTIONS}")
        size = 0
        for fname, ftype, _doc in msg["fields"]:
            if ftype.startswith("enum:") and ftype[5:] not in enums:
                raise SchemaError(f"message {msg['name']}.{fname}: unknown enum {ftype[5:]}")
            if field_type(ftype) not in TYPES:
                raise SchemaError(f"message {msg['name']}.{fname}: unknown type {ftype}")
            size += TYPES[field_type(ftype)][0]
        if size > frame["max_payload_bytes"]:
            raise SchemaError(f"message {msg['name']}: payload {size} B exceeds the maximum")
        msg["size"] = size
    servos = len(enum_values(model, "servo"))
    ids = [c["id"] for c in model["config"]]
    if ids != sorted(ids) or not all(0 < i < 256 for i in ids):
        raise SchemaError("config ids must rise in file order (the EEPROM image's order) and fit a u8")
    for c in model["config"]:
        lo, hi = CONFIG_TYPES.get(c["type"], (None, None))
        if lo is None:
            raise SchemaError(f"config {c['name']}: type must be one of {sorted(CONFIG_TYPES)}")
        if not lo <= c["min"] <= c["max"] <= hi:
            raise SchemaError(f"config {c['name']}: need {lo} <= min <= max <= {hi}")
        per_servo = bool(c.get("per_servo"))
        if per_servo != c["name"].startswith("servo_"):
            raise SchemaError(f"config {c['name']}: per_servo keys, and only they, are named servo_*")
        defaults = servo_defaults(c, servos) if per_servo else [c["default"]]
        if isinstance(c["default"], list) and (not per_servo or len(c["default"]) != servos):
            raise SchemaError(f"config {c['name']}: a list default needs per_servo and {servos} values")
        if not all(c["min"] <= d <= c["max"] for d in defaults):
            raise SchemaError(f"config {c['name']}: default outside min..max")
    every_name = [c["name"] for c in model["config"]] + [w for c in model["config"] for w in c.get("was", [])]
    if any(not isinstance(c.get("was", []), list) or not all(isinstance(w, str) for w in c.get("was", []))
           for c in model["config"]) or len(set(every_name)) != len(every_name):
        raise SchemaError("config: was (former names) must be a list of names no other key has, or had")
    if any(c.get("was") and c.get("per_servo") for c in model["config"]):
        raise SchemaError("config: a per_servo key keeps its name (was is for plain keys)")
    pins = model["pins"]
    if len(pins["servo"]) != servos:
        raise SchemaError(f"pins.servo: {servos} pins expected, in the order of enum servo")
    every_pin = list(pins["servo"]) + [v for k, v in pins.items() if k != "servo"]
    if len(set(every_pin)) != len(every_pin) or not all(0 <= p <= 13 for p in every_pin):
        raise SchemaError("pins: every pin once, each an Uno digital pin 0..13")
    gesture = next(e for e in model["enums"] if e["name"] == "gesture")
    if not contiguous(gesture):
        raise SchemaError("enum gesture: values must be 0, 1, 2, ... in order (the firmware's GESTURES is indexed by them)")
    if "default" not in gesture["greet"]:
        raise SchemaError("enum gesture: default (the culture's own gesture) must have greet = true")
    kinds = enums["event_kind"]
    for kind, enum in model["event_detail"].items():
        if kind not in kinds or enum not in enums:
            raise SchemaError(f"event_detail.{kind}: unknown event kind or enum {enum}")
    welcome = model["welcome_back"]
    if "en" not in welcome or not all(isinstance(k, str) and isinstance(v, str) and v.strip() for k, v in welcome.items()):
        raise SchemaError("cultures.toml [welcome_back]: needs an \"en\" phrase, and language = \"phrase\" entries only")
    culture_ids = [c["id"] for c in model["cultures"]]
    if culture_ids != list(range(len(culture_ids))):
        raise SchemaError("culture ids must be 0, 1, 2, ... in order")
    for c in model["cultures"]:
        if c["gesture"] not in gesture["greet"] or c["gesture"] == "default":
            raise SchemaError(f"culture {c['key']}: gesture {c['gesture']} not allowed (a gesture with greet = true, not default)")
        if not (0 <= c["amplitude_deg"] <= 90 and 100 <= c["duration_ms"] <= 10000):
            raise SchemaError(f"culture {c['key']}: amplitude_deg or duration_ms out of range")
    validate_replies(model)


REPLY_GESTURES = ("bow", "namaste", "wai", "handshake", "wave")  # the gesture replies the second turn watches for
REPLY_ID = re.compile(r"^[a-z]{2,3}/[a-z0-9_]+$")


def validate_replies(model: dict) -> None:
    """The second turn's data: replies, reply_gestures, [reply_defaults] and [second_phrase] (host only)."""
    listed: dict[str, set[str]] = {}
    for c in model["cultures"]:
        replies, gestures = c.get("replies", {}), c.get("reply_gestures", [])
        for pid, spellings in replies.items():
            if not REPLY_ID.match(pid) or not isinstance(spellings, list) or not spellings or \
                    not all(isinstance(x, str) and x.strip() for x in spellings):
                raise SchemaError(f"culture {c['key']}: replies.{pid}: needs an id \"language/name\" and a list of spellings")
            listed.setdefault(pid.split("/")[0], set()).add(c["key"])
        if not isinstance(gestures, list) or any(g not in REPLY_GESTURES for g in gestures):
            raise SchemaError(f"culture {c['key']}: reply_gestures: one of {', '.join(REPLY_GESTURES)} each")
        for g in gestures:
            listed.setdefault(g, set()).add(c["key"])
    for k, v in model["reply_defaults"].items():
        if v not in listed.get(k, ()):
            raise SchemaError(f"cultures.toml [reply_defaults]: {k} = {v!r}: not a culture whose replies list {k}")
    second = model["second_phrase"]
    if "en" not in second or not all(isinstance(v, str) and v.strip() for v in second.values()):
        raise SchemaError("cultures.toml [second_phrase]: needs an \"en\" phrase, and language = \"phrase\" entries only")


def c_header(model: dict) -> str:
    """The firmware's protocol header: constants, enums, message structs, pack and unpack."""
    fr, tm = model["frame"], model["timing"]
    out = [
        "/* seagr_protocol.h: wire constants, enums and message codecs. GENERATED by tools/gen_protocol.py",
        " * from protocol/seagr.toml; do not edit (make generate rewrites it, make test checks it). */",
        "#ifndef SEAGR_PROTOCOL_H",
        "#define SEAGR_PROTOCOL_H",
        "",
        "#include <stdbool.h> /* bool */",
        "#include <stddef.h>  /* offsetof */",
        "#include <stdint.h>  /* uint8_t ... */",
        "",
        "#if defined(__GNUC__)",
        "#define SEAGR_MUST_CHECK __attribute__((warn_unused_result))",
        "#else",
        "#define SEAGR_MUST_CHECK",
        "#endif",
        "",
        "/* A condition the build checks (C11 _Static_assert; static_assert in C++). */",
        "#if defined(__cplusplus)",
        "#define SEAGR_STATIC_ASSERT(cond, msg) static_assert(cond, msg)",
        "#else",
        "#define SEAGR_STATIC_ASSERT(cond, msg) _Static_assert(cond, msg)",
        "#endif",
        "",
        f"#define SEAGR_SCHEMA_HASH 0x{model['hash']:08X}UL",
        f"#define SEAGR_PROTO_VERSION {fr['version']}u",
        f"#define SEAGR_MAX_WIRE_BYTES {fr['max_wire_bytes']}u",
        f"#define SEAGR_MAX_PAYLOAD_BYTES {fr['max_payload_bytes']}u",
        f"#define SEAGR_HEADER_BYTES {fr['header_bytes']}u",
        f"#define SEAGR_CRC_BYTES {fr['crc_bytes']}u",
        f"#define SEAGR_MAX_RAW_BYTES {fr['header_bytes'] + fr['max_payload_bytes'] + fr['crc_bytes']}u",
        f"#define SEAGR_CRC_POLY 0x{fr['crc_poly']:04X}u /* {fr['crc_name']} */",
        f"#define SEAGR_CRC_INIT 0x{fr['crc_init']:04X}u",
        f"#define SEAGR_CRC_CHECK 0x{fr['crc_check']:04X}u /* CRC of \"123456789\" */",
        f"#define SEAGR_BAUD {fr['baud']}UL",
        f"#define SEAGR_Q15_ONE {model['q15']['one']}u",
        f"#define SEAGR_Q15_FALLBACK {model['q15']['fallback']}u /* g_neutral's alpha = beta */",
    ]
    for key, value in tm.items():
        out.append(f"#define SEAGR_{key.upper()} {value}u")
    for key, value in model["limits"].items():
        out.append(f"#define SEAGR_{key.upper()} {value}u")
    ee = model["eeprom"]
    for key, value in ee.items():
        if key == "slots":
            out.append(f"#define SEAGR_EEPROM_SLOTS {len(value)}u")
            for i, addr in enumerate(value):
                out.append(f"#define SEAGR_EEPROM_SLOT{i}_ADDR {addr}u")
        else:
            out.append(f"#define SEAGR_EEPROM_{key.upper()} {value}u")
    out.append("")
    out.extend(c_pins(model))
    for enum in model["enums"]:
        out.append(f"/* {enum['doc']} */")
        out.append(f"enum seagr_{enum['name']} {{")
        for vname, value, doc in enum["values"]:
            out.append(f"    SEAGR_{enum['name'].upper()}_{vname.upper()} = {value}, /* {doc} */")
        out.append("};")
        top = max(v[1] for v in enum["values"])
        out.append(f"#define SEAGR_{enum['name'].upper()}_MAX {top}u")
        out.append("")
        if enum["name"] == "gesture":
            out.extend(c_gesture_rules(enum))
    out.extend(c_config(model))
    for msg in model["messages"]:
        up, name = msg["name"].upper(), msg["name"]
        out.append(f"/* {msg['name'].upper()} (0x{msg['id']:02X}, from {msg['from']}): {msg['doc']} */")
        out.append(f"#define SEAGR_MSG_{up} 0x{msg['id']:02X}u")
        out.append(f"#define SEAGR_MSG_{up}_LEN {msg['size']}u")
        if not msg["fields"]:
            out.append("")
            continue
        out.append(f"typedef struct seagr_{name}_msg {{")
        for fname, ftype, doc in msg["fields"]:
            out.append(f"    {TYPES[field_type(ftype)][1]} {fname}; /* {doc} */")
        out.append(f"}} seagr_{name}_msg_t;")
        out.append("")
        out.append(f"/* Pack {up} into p (at least SEAGR_MSG_{up}_LEN bytes); returns the payload length. */")
        out.append(f"static inline uint8_t seagr_{name}_pack(const seagr_{name}_msg_t *m, uint8_t *p)")
        out.append("{")
        off = 0
        for fname, ftype, _doc in msg["fields"]:
            n = TYPES[field_type(ftype)][0]
            for i in range(n):
                shift = f" >> {8 * i}" if i else ""
                cast = "(uint16_t)" if field_type(ftype) == "i16" else ""
                out.append(f"    p[{off + i}] = (uint8_t)({cast}m->{fname}{shift}); /* byte {off + i}: {fname} */")
            off += n
        out.append(f"    return {msg['size']}u;")
        out.append("}")
        out.append("")
        out.append(f"/* Unpack {up}; false (and m untouched) when len is not exactly SEAGR_MSG_{up}_LEN. */")
        out.append(f"SEAGR_MUST_CHECK static inline bool seagr_{name}_unpack(const uint8_t *p, uint8_t len, seagr_{name}_msg_t *m)")
        out.append("{")
        out.append(f"    if (len != {msg['size']}u) return false;")
        off = 0
        for fname, ftype, _doc in msg["fields"]:
            wt = field_type(ftype)
            n, ctype, _ = TYPES[wt]
            parts = [f"(uint32_t)p[{off + i}] << {8 * i}" if i else f"(uint32_t)p[{off}]" for i in range(n)]
            out.append(f"    m->{fname} = ({ctype})({' | '.join(parts)});")
            off += n
        out.append("    return true;")
        out.append("}")
        out.append("")
    out.append("/* Expected payload length of a message id, or -1 when the id is unknown. */")
    out.append("static inline int16_t seagr_msg_payload_len(uint8_t msg_id)")
    out.append("{")
    out.append("    switch (msg_id) {")
    for msg in model["messages"]:
        out.append(f"    case SEAGR_MSG_{msg['name'].upper()}: return {msg['size']};")
    out.append("    default: return -1;")
    out.append("    }")
    out.append("}")
    out.append("")
    out.append("/* True when the host may send this message id to the firmware. */")
    out.append("static inline bool seagr_msg_from_host(uint8_t msg_id)")
    out.append("{")
    out.append("    switch (msg_id) {")
    for msg in model["messages"]:
        if msg["from"] in ("host", "both"):
            out.append(f"    case SEAGR_MSG_{msg['name'].upper()}:")
    out.append("        return true;")
    out.append("    default: return false;")
    out.append("    }")
    out.append("}")
    out.append("")
    out.append("#endif /* SEAGR_PROTOCOL_H */")
    return "\n".join(out) + "\n"


def c_gesture_rules(enum: dict) -> list[str]:
    """Which gestures GREET may name (the rows' greet flag), and the check that GESTURES has a row for each."""
    out = [f"#define SEAGR_GESTURE_COUNT {len(enum['values'])}u /* ids 0 .. count - 1 */",
           "",
           "/* True when GREET may name this gesture (protocol/seagr.toml: the gesture rows' greet flag). */",
           "static inline bool seagr_gesture_greet_allowed(uint8_t gesture)",
           "{",
           "    switch (gesture) {"]
    out.extend(f"    case SEAGR_GESTURE_{name.upper()}:" for name in enum["greet"])
    out.extend(["        return true;",
                "    default:",
                "        return false;",
                "    }",
                "}",
                "",
                "/* The gesture table (seagr_gesture.c) must hold one row per gesture id, in id order: a gesture added",
                " * to protocol/seagr.toml without its row fails the build (as nanopb's generated PB_STATIC_ASSERT). */",
                "#define SEAGR_GESTURE_TABLE_CHECK(table) \\",
                "    SEAGR_STATIC_ASSERT(sizeof(table) / sizeof((table)[0]) == SEAGR_GESTURE_COUNT, \\",
                '                        "GESTURES needs one row per gesture of protocol/seagr.toml")',
                ""])
    return out


def c_pins(model: dict) -> list[str]:
    """The Uno pin map: each pin's number and port bit, the servo channels' port bit tables and masks."""
    pins = model["pins"]
    out = ["/* Uno pin map (DESIGN section 2): pin number and its bit in PORTD (D0-D7) or PORTB (D8-D13). */"]
    for name, pin in pins.items():
        if name == "servo":
            continue
        port, bit = pin_port(pin)
        out.append(f"#define SEAGR_PIN_{name.upper()} {pin}u /* P{port}{bit} */")
        out.append(f"#define SEAGR_PIN_{name.upper()}_BIT {bit}u")
        out.append(f"#define SEAGR_PIN_{name.upper()}_ON_PORTB {1 if port == 'B' else 0}")
    servos = enum_values(model, "servo")
    out.append(f"#define SEAGR_SERVO_COUNT {len(servos)}u")
    masks = {"B": 0, "D": 0}
    tables = {"B": [], "D": []}
    for (sname, _v, _d), pin in zip(servos, pins["servo"]):
        port, bit = pin_port(pin)
        out.append(f"#define SEAGR_PIN_SERVO_{sname.upper()} {pin}u /* P{port}{bit} */")
        masks[port] |= 1 << bit
        for q in "BD":
            tables[q].append(f"0x{1 << bit:02X}u" if q == port else "0u")
    for q in "BD":
        out.append(f"#define SEAGR_SERVO_PORT{q}_MASK 0x{masks[q]:02X}u")
        out.append(f"#define SEAGR_SERVO_PORT{q}_BITS {{{', '.join(tables[q])}}} /* per channel, enum servo order */")
    out.append("")
    return out


def c_config(model: dict) -> list[str]:
    """The configuration: struct, defaults, ranges and the field table seagr_config.c walks."""
    servos = len(enum_values(model, "servo"))
    cfg = model["config"]
    plain = [c for c in cfg if not c.get("per_servo")]
    servo = [c for c in cfg if c.get("per_servo")]
    data_bytes = config_data_bytes(model)
    out = [
        f"/* Configuration (protocol/seagr.toml [[config]]): {len(cfg)} keys, {data_bytes} bytes in an EEPROM image. */",
        f"#define SEAGR_CONFIG_LAYOUT 0x{model['config_layout']:04X}u /* changes whenever the keys change */",
        f"#define SEAGR_CONFIG_KEYS {len(cfg)}u",
        f"#define SEAGR_CONFIG_DATA_BYTES {data_bytes}u",
    ]
    readable = readable_layouts(model)
    out.append("/* (layout id, data bytes) of the images this firmware decodes over its defaults: the key sets of")
    out.append(" * the first n keys whose data is a prefix of this image's (older firmwares; the last is this one). */")
    out.append(f"#define SEAGR_CONFIG_READABLE_LAYOUTS {len(readable)}u")
    out.append("#define SEAGR_CONFIG_READABLE_INIT { " + ", ".join(f"{{0x{lid:04X}u, {nb}u}}" for lid, nb in readable) + " }")
    for c in cfg:
        up = c["name"].upper()
        if not isinstance(c["default"], list):
            out.append(f"#define SEAGR_CONFIG_{up}_DEFAULT {c['default']}")
        out.append(f"#define SEAGR_CONFIG_{up}_MIN {c['min']}")
        out.append(f"#define SEAGR_CONFIG_{up}_MAX {c['max']}")
    out.append("")
    out.append("/* One servo's calibration (the per_servo keys without their servo_ prefix). */")
    out.append("typedef struct seagr_servo_cal {")
    for c in servo:
        out.append(f"    {CONFIG_C_TYPES[c['type']]} {c['name'][6:]}; /* {c['doc']} */")
    out.append("} seagr_servo_cal_t;")
    out.append("")
    out.append("/* Everything CONFIG_GET / CONFIG_SET can reach. */")
    out.append("typedef struct seagr_config {")
    for c in plain:
        out.append(f"    {CONFIG_C_TYPES[c['type']]} {c['name']}; /* {c['doc']} */")
    out.append("    seagr_servo_cal_t servo[SEAGR_SERVO_COUNT];")
    out.append("} seagr_config_t;")
    out.append("")
    per = [servo_defaults(c, servos) for c in servo]
    cals = ", ".join("{" + ", ".join(str(d[i]) for d in per) + "}" for i in range(servos))
    out.append("/* The default configuration, as an initializer of seagr_config_t. */")
    out.append("#define SEAGR_CONFIG_DEFAULTS_INIT { " + ", ".join(str(c["default"]) for c in plain) + ", {" + cals + "} }")
    out.append("")
    out.append("/* How a config value is stored. */")
    out.append("enum seagr_cfg_kind { SEAGR_CFG_U8 = 0, SEAGR_CFG_U16 = 1, SEAGR_CFG_I8 = 2 };")
    out.append("")
    out.append("/* One key: id, storage, per servo, offset in seagr_config_t (or seagr_servo_cal_t), range. */")
    out.append("typedef struct seagr_config_field {")
    out.append("    uint8_t key;")
    out.append("    uint8_t kind;       /* enum seagr_cfg_kind */")
    out.append("    uint8_t per_servo;")
    out.append("    uint8_t offset;")
    out.append("    int16_t min;")
    out.append("    int16_t max;")
    out.append("} seagr_config_field_t;")
    out.append("")
    out.append("/* Every key in id order (the EEPROM image's order; each run of per-servo keys goes servo by servo). */")
    out.append("#define SEAGR_CONFIG_FIELDS_INIT { \\")
    for c in cfg:
        ps = bool(c.get("per_servo"))
        off = f"offsetof(seagr_servo_cal_t, {c['name'][6:]})" if ps else f"offsetof(seagr_config_t, {c['name']})"
        out.append(f"    {{SEAGR_CONFIG_KEY_{c['name'].upper()}, {CONFIG_C_KIND[c['type']]}, {int(ps)}u, "
                   f"(uint8_t){off}, {c['min']}, {c['max']}}}, \\")
    out.append("}")
    out.append("")
    out.append("/* True for the keys that take a servo index (the per_servo keys). */")
    out.append("static inline bool seagr_config_key_per_servo(uint8_t key)")
    out.append("{")
    out.append("    switch (key) {")
    out.extend(f"    case SEAGR_CONFIG_KEY_{c['name'].upper()}:" for c in servo)
    out.append("        return true;")
    out.append("    default:")
    out.append("        return false;")
    out.append("    }")
    out.append("}")
    out.append("")
    return out


def c_cultures(model: dict) -> str:
    """The firmware's culture table: culture id -> gesture, G_base and T_base."""
    out = [
        "/* seagr_cultures.h: culture id -> gesture, G_base, T_base. GENERATED by tools/gen_protocol.py",
        " * from protocol/cultures.toml; do not edit. */",
        "#ifndef SEAGR_CULTURES_H",
        "#define SEAGR_CULTURES_H",
        "",
        '#include "seagr_protocol.h" /* enum seagr_gesture */',
        "",
        "typedef struct seagr_culture {",
        "    uint8_t gesture;        /* enum seagr_gesture */",
        "    uint8_t amplitude_deg;  /* G_base: primary joint excursion before alpha */",
        "    uint16_t duration_ms;   /* T_base: nominal duration before beta */",
        "} seagr_culture_t;",
        "",
        f"#define SEAGR_CULTURE_COUNT {len(model['cultures'])}u",
    ]
    for c in model["cultures"]:
        out.append(f"#define SEAGR_CULTURE_{c['key'].upper()} {c['id']}u")
    out.append("")
    out.append("#define SEAGR_CULTURE_TABLE { \\")
    for c in model["cultures"]:
        out.append(f"    {{SEAGR_GESTURE_{c['gesture'].upper()}, {c['amplitude_deg']}u, {c['duration_ms']}u}}, /* {c['id']}: {c['key']} */ \\")
    out.append("}")
    out.append("")
    out.append("#endif /* SEAGR_CULTURES_H */")
    return "\n".join(out) + "\n"


def py_module(model: dict) -> str:
    """The host's protocol module: constants, IntEnums, message dataclasses and the catalogue."""
    fr, tm = model["frame"], model["timing"]
    out = [
        '"""Wire constants, enums, messages and the culture catalogue. GENERATED by tools/gen_protocol.py; do not edit."""',
        "from __future__ import annotations",
        "",
        "import struct",
        "from dataclasses import astuple, dataclass",
        "from enum import IntEnum, IntFlag",
        "from typing import ClassVar",
        "",
        f"SCHEMA_HASH = 0x{model['hash']:08X}",
        f"PROTO_VERSION = {fr['version']}",
        f"MAX_WIRE_BYTES = {fr['max_wire_bytes']}",
        f"MAX_PAYLOAD_BYTES = {fr['max_payload_bytes']}",
        f"HEADER_BYTES = {fr['header_bytes']}",
        f"CRC_BYTES = {fr['crc_bytes']}",
        f"MAX_RAW_BYTES = {fr['header_bytes'] + fr['max_payload_bytes'] + fr['crc_bytes']}",
        f"CRC_NAME = {fr['crc_name']!r}",
        f"CRC_POLY = 0x{fr['crc_poly']:04X}",
        f"CRC_INIT = 0x{fr['crc_init']:04X}",
        f"CRC_CHECK = 0x{fr['crc_check']:04X}",
        f"BAUD = {fr['baud']}",
        f"Q15_ONE = {model['q15']['one']}",
        f"Q15_FALLBACK = {model['q15']['fallback']}  # g_neutral's alpha = beta",
    ]
    for key, value in tm.items():
        out.append(f"{key.upper()} = {value}")
    for key, value in model["limits"].items():
        out.append(f"{key.upper()} = {value}")
    for key, value in model["pins"].items():
        if key != "servo":
            out.append(f"{key.upper()}_PIN = {value}")
    out.append(f"CONFIG_LAYOUT = 0x{model['config_layout']:04X}")
    out.append("# (layout id, data bytes) of the older key sets (the first n keys) the firmware decodes over its defaults")
    out.append(f"CONFIG_READABLE_LAYOUTS = {tuple(readable_layouts(model))!r}")
    ee = model["eeprom"]
    for key, value in ee.items():
        out.append(f"EEPROM_{key.upper()} = {tuple(value) if isinstance(value, list) else value}")
    out.append(f"CONFIG_DATA_BYTES = {config_data_bytes(model)}")
    out.append(f"CONFIG_IMAGE_BYTES = {ee['header_bytes'] + config_data_bytes(model) + model['frame']['crc_bytes']}")
    out.append("")
    for enum in model["enums"]:
        base = "IntFlag" if enum["name"] in ("capability", "status_flag") else "IntEnum"
        cls = "".join(p.capitalize() for p in enum["name"].split("_"))
        out.append("")
        out.append(f"class {cls}({base}):")
        out.append(f'    """{enum["doc"]}"""')
        out.append("")
        for vname, value, doc in enum["values"]:
            out.append(f"    {vname.upper()} = {value}  # {doc}")
        out.append("")
    greet = enum_model(model, "gesture")["greet"]
    out.append("")
    out.append("# The gestures GREET may name (protocol/seagr.toml: the gesture rows' greet flag); the board NACKs")
    out.append("# any other with bad_gesture.")
    out.append("GREET_GESTURES: frozenset[Gesture] = frozenset({" + ", ".join(f"Gesture.{g.upper()}" for g in greet) + "})")
    out.extend(py_tables(model))
    out.append("")
    out.append("")
    out.append("@dataclass(frozen=True)")
    out.append("class Message:")
    out.append('    """Base of every message: ID, FROM, FORMAT (struct, little-endian) and SIZE."""')
    out.append("")
    out.append("    ID: ClassVar[int]")
    out.append("    FROM: ClassVar[str]")
    out.append("    FORMAT: ClassVar[struct.Struct]")
    out.append("    SIZE: ClassVar[int]")
    out.append("")
    out.append("    def pack(self) -> bytes:")
    out.append('        """The payload bytes."""')
    out.append("        return self.FORMAT.pack(*astuple(self))")
    out.append("")
    out.append("    @classmethod")
    out.append("    def unpack(cls, payload: bytes) -> Message:")
    out.append('        """Decode a payload; ValueError when its length is wrong."""')
    out.append("        if len(payload) != cls.SIZE:")
    out.append("            raise ValueError(f\"{cls.__name__}: payload is {len(payload)} B, expected {cls.SIZE}\")")
    out.append("        return cls(*cls.FORMAT.unpack(payload))")
    for msg in model["messages"]:
        cls = "".join(p.capitalize() for p in msg["name"].split("_"))
        fmt = "<" + "".join(TYPES[field_type(t)][2] for _n, t, _d in msg["fields"])
        out.append("")
        out.append("")
        out.append("@dataclass(frozen=True)")
        out.append(f"class {cls}(Message):")
        out.append(f'    """{msg["doc"]}"""')
        out.append("")
        out.append(f"    ID: ClassVar[int] = 0x{msg['id']:02X}")
        out.append(f"    FROM: ClassVar[str] = {msg['from']!r}")
        out.append(f"    FORMAT: ClassVar[struct.Struct] = struct.Struct({fmt!r})")
        out.append(f"    SIZE: ClassVar[int] = {msg['size']}")
        for fname, ftype, doc in msg["fields"]:
            out.append(f"    {fname}: int  # {ftype}: {doc}")
    out.append("")
    out.append("")
    names = ", ".join("".join(p.capitalize() for p in m["name"].split("_")) for m in model["messages"])
    out.append(f"MESSAGES: dict[int, type[Message]] = {{m.ID: m for m in ({names})}}")
    out.append("")
    out.append("# The culture catalogue of protocol/cultures.toml, as plain data.")
    out.append("CULTURES: tuple[dict, ...] = (")
    for c in model["cultures"]:
        out.append(f"    {c!r},")
    out.append(")")
    out.append("")
    out.append("# The returning visitor's phrase by language (cultures.toml [welcome_back]).")
    out.append(f"WELCOME_BACK: dict[str, str] = {model['welcome_back']!r}")
    out.append("")
    out.append("# The culture answering a shared reply language or gesture (cultures.toml [reply_defaults]).")
    out.append(f"REPLY_DEFAULTS: dict[str, str] = {model['reply_defaults']!r}")
    out.append("")
    out.append("# The warm neutral second phrase by language (cultures.toml [second_phrase]).")
    out.append(f"SECOND_PHRASE: dict[str, str] = {model['second_phrase']!r}")
    out.append(f"REPLY_GESTURES: tuple[str, ...] = {REPLY_GESTURES!r}")
    return "\n".join(out) + "\n"


def py_tables(model: dict) -> list[str]:
    """SERVO_PINS, EVENT_DETAIL and CONFIG_SPECS for the host."""
    servos = enum_values(model, "servo")
    out = ["", "", "# Arduino Uno pin of each servo channel (DESIGN section 2)."]
    out.append("SERVO_PINS: dict[Servo, int] = {" +
               ", ".join(f"Servo.{n.upper()}: {pin}" for (n, _v, _d), pin in zip(servos, model["pins"]["servo"])) + "}")
    out.append("")
    out.append("# The enum EVENT.detail holds for an event kind (the others send 0).")
    out.append("EVENT_DETAIL: dict[EventKind, type[IntEnum]] = {" +
               ", ".join(f"EventKind.{k.upper()}: {cls_name(v)}" for k, v in model["event_detail"].items()) + "}")
    out.append("")
    out.append("")
    out.append("@dataclass(frozen=True)")
    out.append("class ConfigSpec:")
    out.append('    """One configuration key: its default (a tuple per servo for per-servo keys), range, unit and meaning."""')
    out.append("")
    out.append("    key: ConfigKey")
    out.append("    type: str")
    out.append("    default: int | tuple[int, ...]")
    out.append("    minimum: int")
    out.append("    maximum: int")
    out.append("    per_servo: bool")
    out.append("    unit: str")
    out.append("    doc: str")
    out.append("")
    out.append("")
    out.append("CONFIG_SPECS: dict[ConfigKey, ConfigSpec] = {")
    for c in model["config"]:
        ps = bool(c.get("per_servo"))
        default = tuple(servo_defaults(c, len(servos))) if ps else c["default"]
        out.append(f"    ConfigKey.{c['name'].upper()}: ConfigSpec(ConfigKey.{c['name'].upper()}, {c['type']!r}, {default!r}, "
                   f"{c['min']}, {c['max']}, {ps}, {c['unit']!r},")
        out.append(f"                                {c['doc']!r}),")
    out.append("}")
    out.append("")
    out.append("# Former names of renamed keys (seagr.toml \"was\"): a backup or --set that uses one still means the key.")
    out.append("CONFIG_FORMER_NAMES: dict[str, ConfigKey] = {" +
               ", ".join(f"{w!r}: ConfigKey.{c['name'].upper()}" for c in model["config"] for w in c.get("was", [])) + "}")
    return out


def md_cell(text: str) -> str:
    """Text for a markdown table cell: a | in it is escaped, so it does not end the cell."""
    return text.replace("|", "\\|")


def md_eeprom(model: dict) -> list[str]:
    """PROTOCOL.md's EEPROM paragraph: where the slots are and what an image holds, byte by byte."""
    ee, cfg = model["eeprom"], model["config"]
    servos = [n for n, _v, _d in enum_values(model, "servo")]
    parts, i = [], 0
    while i < len(cfg):
        j = i
        while j < len(cfg) and cfg[j].get("per_servo") and cfg[i].get("per_servo"):
            j += 1
        if j == i:
            parts.append(f"`{cfg[i]['name']}`")
            i += 1
        else:
            parts.append(f"[for each servo in turn ({', '.join(servos)}): " + ", ".join(f"`{c['name']}`" for c in cfg[i:j]) + "]")
            i = j
    data = config_data_bytes(model)
    image = ee["header_bytes"] + data + model["frame"]["crc_bytes"]
    return [
        f"EEPROM: two slots at addresses {' and '.join(map(str, ee['slots']))}. A slot image ({image} bytes) is: magic "
        f"0x{ee['magic']:02X}, the layout id (u16, little-endian), a sequence number (u8; of two valid slots the one "
        f"whose number is ahead of the other's, counting modulo 256, is in force), the data length (u8, {data} here), "
        f"the data ({', '.join(parts)}; each value little-endian, u16 2 bytes, u8 and i8 1 byte), and the CRC "
        f"(CRC-16/CCITT-FALSE over every byte before it, high byte first). Firmware before the slots kept one image at "
        f"address {ee['legacy_addr']}: magic, layout {ee['legacy_layout']} (u8), data length {ee['legacy_data_bytes']} "
        f"(u8), {ee['legacy_data_bytes']} data bytes in the same order, CRC.",
        "",
    ]


def md_section(model: dict) -> str:
    """PROTOCOL.md's generated part: frame constants, message layouts, enums and cultures."""
    fr = model["frame"]
    out = [MD_BEGIN, "", f"Schema hash: `0x{model['hash']:08X}` (protocol version {fr['version']}).", ""]
    out.append(f"- CRC: **{fr['crc_name']}** (poly 0x{fr['crc_poly']:04X}, init 0x{fr['crc_init']:04X}, "
               f"no reflection, no final XOR); check value for `123456789`: **0x{fr['crc_check']:04X}**.")
    raw_max = fr["header_bytes"] + fr["max_payload_bytes"] + fr["crc_bytes"]
    out.append(f"- At most {fr['max_wire_bytes']} bytes per frame on the wire, the 0x00 delimiter included (at most "
               f"{fr['max_wire_bytes'] - 1} COBS bytes before it); at most {raw_max} raw bytes "
               f"({fr['header_bytes']} header, at most {fr['max_payload_bytes']} payload, {fr['crc_bytes']} CRC).")
    out.append("")
    out.append("### Messages")
    out.append("")
    for msg in model["messages"]:
        out.append(f"#### `{msg['name'].upper()}` 0x{msg['id']:02X}, from {msg['from']}, {msg['size']} payload bytes")
        out.append("")
        out.append(msg["doc"])
        out.append("")
        if msg["fields"]:
            out.append("| byte | field | type | meaning |")
            out.append("|---|---|---|---|")
            off = 0
            for fname, ftype, doc in msg["fields"]:
                n = TYPES[field_type(ftype)][0]
                span = f"{off}" if n == 1 else f"{off}-{off + n - 1}"
                out.append(f"| {span} | `{fname}` | {ftype} | {md_cell(doc)} |")
                off += n
            out.append("")
    out.append("### Configuration keys")
    out.append("")
    out.append(f"EEPROM layout id `0x{model['config_layout']:04X}`. Per-servo keys take the servo index, the others index 0.")
    out.append("")
    out.append("| id | key | type | default | range | unit | meaning |")
    out.append("|---|---|---|---|---|---|---|")
    for c in model["config"]:
        d = c["default"]
        default = ", ".join(map(str, d)) if isinstance(d, list) else str(d)
        if c.get("per_servo") and not isinstance(d, list):
            default += " (every servo)"
        was = "".join(f" (formerly `{w}`)" for w in c.get("was", []))
        out.append(f"| {c['id']} | `{c['name']}`{was} | {c['type']} | {default} | {c['min']}..{c['max']} | {c['unit']} | {md_cell(c['doc'])} |")
    out.append("")
    out.append("A value inside its range is still refused (NACK `bad_value`) when it breaks a rule between keys: "
               "\"Configuration rules\" above.")
    out.append("")
    out.extend(md_eeprom(model))
    out.append("### Pins and limits")
    out.append("")
    servos = enum_values(model, "servo")
    out.append("Servo pins: " + ", ".join(f"{n} D{p}" for (n, _v, _d), p in zip(servos, model["pins"]["servo"])) +
               "; " + ", ".join(f"{k} D{v}" for k, v in model["pins"].items() if k != "servo") + ".")
    out.append("")
    out.append("Timing: " + ", ".join(f"`{k}` = {v}" for k, v in model["timing"].items()) +
               f"; {model['frame']['baud']} baud.")
    out.append("")
    out.append("Limits: " + ", ".join(f"`{k}` = {v}" for k, v in model["limits"].items()) +
               f"; g_neutral's alpha = beta = {model['q15']['fallback']} (Q1.15).")
    out.append("")
    out.append("EVENT detail: " + ", ".join(f"`{k}` -> `{v}`" for k, v in model["event_detail"].items()) + "; 0 otherwise.")
    out.append("")
    out.append("### Enums")
    out.append("")
    for enum in model["enums"]:
        out.append(f"`{enum['name']}`: {enum['doc']} " +
                   ", ".join(f"{v[1]} `{v[0]}`" for v in enum["values"]) + ".")
        if "greet" in enum:
            refused = [f"{v[1]} `{v[0]}`" for v in enum["values"] if v[0] not in enum["greet"]]
            top = max(v[1] for v in enum["values"])
            out.append(f"GREET may name: {', '.join(f'`{g}`' for g in enum['greet'])} (the rows' `greet` flag). "
                       f"GREET may not name: {', '.join(refused)}, or any value above {top}: NACK `bad_gesture`.")
        out.append("")
    out.append("### Cultures")
    out.append("")
    out.append("| id | key | countries | gesture | G_base (deg) | T_base (ms) | language | phrase |")
    out.append("|---|---|---|---|---|---|---|---|")
    for c in model["cultures"]:
        countries = ", ".join(sorted({f"{a2}/{a3}" for a2, a3, _n in c["countries"]})) or "any other"
        out.append(f"| {c['id']} | {c['key']} | {countries} | {c['gesture']} | {c['amplitude_deg']} | "
                   f"{c['duration_ms']} | {c['language']} | {c['phrase']} |")
    out.append("")
    out.append(MD_END)
    return "\n".join(out)


def render(model: dict) -> dict[Path, str]:
    """Every generated file's full text, by path."""
    md = PROTOCOL_MD.read_text(encoding="utf-8")
    begin, end = md.find(MD_BEGIN), md.find(MD_END)
    if begin < 0 or end < begin:
        raise SchemaError(f"{PROTOCOL_MD}: generated-section markers missing")
    md = md[:begin] + md_section(model) + md[end + len(MD_END):]
    return {C_HEADER: c_header(model), C_CULTURES: c_cultures(model), PY_MODULE: py_module(model),
            PROTOCOL_MD: md}


def main(argv: list[str] | None = None) -> int:
    """Write the generated files, or with --check report the stale ones and exit 1."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--check", action="store_true", help="fail when a generated file is stale")
    args = parser.parse_args(argv)
    try:
        files = render(load())
    except (SchemaError, OSError, tomllib.TOMLDecodeError, KeyError, ValueError) as exc:
        print(f"gen_protocol: {exc}", file=sys.stderr)
        return 2
    stale = [p for p, text in files.items() if not p.exists() or p.read_text(encoding="utf-8") != text]
    if args.check:
        for p in stale:
            print(f"gen_protocol: stale: {p.relative_to(ROOT)} (run make generate)", file=sys.stderr)
        return 1 if stale else 0
    for p in stale:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(files[p], encoding="utf-8")
        print(f"gen_protocol: wrote {p.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
