"""PROTOCOL.md checked as a reader uses it: its tables and quoted values parsed as markdown and compared with seagr.toml, its rules between configuration keys with the firmware."""
from __future__ import annotations

import hashlib
import json
import random
import re
import tomllib
from pathlib import Path

import pytest
from seagr import _protocol as P

ROOT = Path(__file__).resolve().parent.parent
DOC = (ROOT / "protocol" / "PROTOCOL.md").read_text(encoding="utf-8")
SCHEMA = tomllib.loads((ROOT / "protocol" / "seagr.toml").read_text(encoding="utf-8"))
CULTURES = tomllib.loads((ROOT / "protocol" / "cultures.toml").read_text(encoding="utf-8"))
MARK = "<!-- BEGIN GENERATED"
PROSE, GENERATED = DOC[:DOC.index(MARK)], DOC[DOC.index(MARK):]
WORDS = re.sub(r"\s+", " ", PROSE)  # the prose as a reader reads it: line breaks are spaces
WIDTH = {"u8": 1, "u16": 2, "u32": 4, "i16": 2}
SERVOS = [row[0] for e in SCHEMA["enum"] if e["name"] == "servo" for row in e["values"]]


def enum_rows(name: str) -> list[tuple[str, int]]:
    """(name, value) of one enum of seagr.toml; config_key is made of the [[config]] entries."""
    if name == "config_key":
        return [(c["name"], c["id"]) for c in SCHEMA["config"]]
    (enum,) = [e for e in SCHEMA["enum"] if e["name"] == name]
    return [(row[0], row[1]) for row in enum["values"]]


def table_after(text: str, heading: str) -> list[list[str]]:
    """The cells of the table whose header row is heading, or of the first table after the text heading (the header
    row and its rule dropped)."""
    lines = text[text.index(heading):].splitlines()
    start = 0 if heading.startswith("|") else next(i for i, line in enumerate(lines) if i and line.strip().startswith("|"))
    rows = []
    for line in lines[start:]:
        line = line.strip()
        if not line.startswith("|"):
            break
        cells = re.split(r"(?<!\\)\|", line[1:-1])  # a cell's own | is written \|
        rows.append([cell.strip().replace("\\|", "|") for cell in cells])
    assert set(rows[1][0]) <= set("-:"), f"{heading}: no header rule"
    return rows[2:]


def ticked(cell: str) -> list[str]:
    """The `names` in a cell."""
    return re.findall(r"`([^`]+)`", cell)


def doc_messages() -> dict[str, dict]:
    """Each message section of the document: id, sender, size and its field rows."""
    out = {}
    for m in re.finditer(r"^#### `(\w+)` 0x([0-9A-F]{2}), from (\w+), (\d+) payload bytes$", GENERATED, re.MULTILINE):
        body = GENERATED[m.end():].split("\n#### ", 1)[0].split("\n### ", 1)[0]
        doc = body.strip().split("\n\n", 1)[0]
        fields = table_after(body, doc) if "| byte |" in body else []
        out[m.group(1)] = {"id": int(m.group(2), 16), "from": m.group(3), "size": int(m.group(4)),
                           "doc": doc, "fields": fields}
    return out


def test_message_sections_match_the_definition():
    messages = doc_messages()
    assert list(messages) == [m["name"].upper() for m in SCHEMA["message"]]
    for m in SCHEMA["message"]:
        got = messages[m["name"].upper()]
        assert (got["id"], got["from"], got["doc"]) == (m["id"], m["from"], m["doc"]), m["name"]
        offset, rows = 0, []
        for name, ftype, doc in m["fields"]:
            n = WIDTH["u8" if ftype.startswith("enum:") else ftype]
            rows.append([str(offset) if n == 1 else f"{offset}-{offset + n - 1}", f"`{name}`", ftype, doc])
            offset += n
        assert got["fields"] == rows, m["name"]
        assert got["size"] == offset <= SCHEMA["frame"]["max_payload_bytes"], m["name"]


def test_enum_lines_match_the_definition():
    names = [e["name"] for e in SCHEMA["enum"]] + ["config_key"]
    for name in names:
        m = re.search(rf"^`{name}`: (.*)\.$", GENERATED, re.MULTILINE)
        assert m, f"enum {name} is not in PROTOCOL.md"
        values = re.findall(r"(\d+) `(\w+)`(?:, |$)", m.group(1))
        assert [(v, int(n)) for n, v in values] == enum_rows(name), name


def test_greet_gestures_stated_both_ways():
    (gesture,) = [e for e in SCHEMA["enum"] if e["name"] == "gesture"]
    allowed = [row[0] for row in gesture["values"] if row[3]["greet"]]
    refused = [f"{row[1]} `{row[0]}`" for row in gesture["values"] if not row[3]["greet"]]
    m = re.search(r"^GREET may name: (.*?) \(the rows' `greet` flag\)\. GREET may not name: (.*), or any value above (\d+)",
                  GENERATED, re.MULTILINE)
    assert m, "the GREET gesture line is missing"
    assert ticked(m.group(1)) == allowed
    assert m.group(2).split(", ") == refused
    assert int(m.group(3)) == max(row[1] for row in gesture["values"])
    assert P.GREET_GESTURES == {P.Gesture[g.upper()] for g in allowed}


def test_configuration_table_matches_the_definition():
    rows = table_after(GENERATED, "### Configuration keys")
    assert len(rows) == len(SCHEMA["config"])
    for cells, c in zip(rows, SCHEMA["config"]):
        ident, key, ctype, default, span, unit, doc = cells
        assert int(ident) == c["id"] and ticked(key) == [c["name"], *c.get("was", [])], c["name"]
        assert (ctype, unit, doc) == (c["type"], c["unit"], c["doc"]), c["name"]
        lo, hi = (int(v) for v in re.fullmatch(r"(-?\d+)\.\.(-?\d+)", span).groups())
        assert (lo, hi) == (c["min"], c["max"]), c["name"]
        d = c["default"]
        if isinstance(d, list):
            assert [int(v) for v in default.split(", ")] == d, c["name"]
        else:
            assert default == (f"{d} (every servo)" if c.get("per_servo") else str(d)), c["name"]


def test_frame_limits_pins_and_event_details_match():
    fr = SCHEMA["frame"]
    raw = fr["header_bytes"] + fr["max_payload_bytes"] + fr["crc_bytes"]
    assert (f"At most {fr['max_wire_bytes']} bytes per frame on the wire, the 0x00 delimiter included (at most "
            f"{fr['max_wire_bytes'] - 1} COBS bytes before it); at most {raw} raw bytes ({fr['header_bytes']} header, "
            f"at most {fr['max_payload_bytes']} payload, {fr['crc_bytes']} CRC)") in GENERATED
    m = re.search(r"poly 0x([0-9A-F]{4}), init 0x([0-9A-F]{4}).*check value for `123456789`: \*\*0x([0-9A-F]{4})\*\*", GENERATED)
    assert tuple(int(g, 16) for g in m.groups()) == (fr["crc_poly"], fr["crc_init"], fr["crc_check"])
    # the prose states the same sizes in words
    assert f"A raw frame is 4 to {raw} bytes" in WORDS and f"at most {fr['max_wire_bytes']} bytes *including* its 0x00" in WORDS
    timing = re.search(r"^Timing: (.*); (\d+) baud\.$", GENERATED, re.MULTILINE)
    assert {k: int(v) for k, v in re.findall(r"`(\w+)` = (\d+)", timing.group(1))} == SCHEMA["timing"]
    assert int(timing.group(2)) == fr["baud"] and f"UART0 at {fr['baud']} 8N1" in WORDS
    limits = dict(re.findall(r"`(\w+)` = (\d+)", re.search(r"^Limits: (.*)$", GENERATED, re.MULTILINE).group(1)))
    assert {k: int(v) for k, v in limits.items()} == SCHEMA["limits"]
    assert f"g_neutral's alpha = beta = {SCHEMA['q15']['fallback']}" in GENERATED
    pins = dict(re.findall(r"(\w+) D(\d+)", re.search(r"^Servo pins: (.*)$", GENERATED, re.MULTILINE).group(1)))
    want = dict(zip(SERVOS, SCHEMA["pins"]["servo"])) | {k: v for k, v in SCHEMA["pins"].items() if k != "servo"}
    assert {k: int(v) for k, v in pins.items()} == want
    details = dict(re.findall(r"`(\w+)` -> `(\w+)`", re.search(r"^EVENT detail: (.*)$", GENERATED, re.MULTILINE).group(1)))
    assert details == SCHEMA["event_detail"]


def test_culture_table_matches_the_catalogue():
    rows = table_after(GENERATED, "### Cultures")
    assert len(rows) == len(CULTURES["culture"])
    for cells, c in zip(rows, CULTURES["culture"]):
        assert [cells[0], cells[1], cells[3], cells[4], cells[5], cells[6], cells[7]] == [
            str(c["id"]), c["key"], c["gesture"], str(c["amplitude_deg"]), str(c["duration_ms"]), c["language"], c["phrase"]]
    assert f"culture_count`: the cultures in the firmware's table (the \"Cultures\" table below: {len(CULTURES['culture'])})" in WORDS


def test_schema_hash_recipe_in_the_prose_gives_the_stated_hash():
    """The Python expression the prose gives, run on the two files, yields the hash the document and the code state."""
    m = re.search(r"In Python: `(.*?)`\.", PROSE, re.DOTALL)
    assert m, "the schema hash recipe is missing"
    expression = re.sub(r"\s*\n\s*", " ", m.group(1)).replace("( ", "(")
    value = eval(expression, {"__builtins__": {}, "int": int, "hashlib": hashlib, "json": json},
                 {"S": SCHEMA, "C": CULTURES})
    stated = int(re.search(r"^Schema hash: `0x([0-9A-F]{8})`", GENERATED, re.MULTILINE).group(1), 16)
    assert value == stated == P.SCHEMA_HASH


def test_eeprom_image_and_layout_recipe_match():
    cfg, ee = SCHEMA["config"], SCHEMA["eeprom"]
    width = {"u16": 2, "u8": 1, "i8": 1}
    data = sum(width[c["type"]] * (len(SERVOS) if c.get("per_servo") else 1) for c in cfg)
    line = re.search(r"^EEPROM: two slots at addresses (\d+) and (\d+)\. A slot image \((\d+) bytes\) is: magic 0x([0-9A-F]{2}),"
                     r".*the data length \(u8, (\d+) here\), the data \((.*?); each value", GENERATED, re.MULTILINE)
    assert [int(line.group(1)), int(line.group(2))] == ee["slots"]
    assert int(line.group(3)) == ee["header_bytes"] + data + SCHEMA["frame"]["crc_bytes"]
    assert (int(line.group(4), 16), int(line.group(5))) == (ee["magic"], data)
    assert ticked(line.group(6)) == [c["name"] for c in cfg]  # id order, the per-servo run in one group
    servo_group = re.search(r"\[for each servo in turn \((.*?)\): (.*?)\]", line.group(6))
    assert servo_group.group(1).split(", ") == SERVOS
    assert ticked(servo_group.group(2)) == [c["name"] for c in cfg if c.get("per_servo")]
    m = re.search(r"servo index: in Python `(.*?)` for the `\[\[config\]\]` entries K", WORDS)
    assert m, "the layout id recipe is missing"
    expression = m.group(1).replace("( ", "(").replace(" ]", "]")
    value = eval(expression, {"__builtins__": {}, "int": int, "bool": bool, "hashlib": hashlib, "json": json}, {"K": cfg})
    stated = int(re.search(r"^EEPROM layout id `0x([0-9A-F]{4})`", GENERATED, re.MULTILINE).group(1), 16)
    assert value == stated == P.CONFIG_LAYOUT


def test_hello_values_stated_match_the_firmware():
    header = (ROOT / "firmware" / "arduino" / "lib" / "seagr" / "seagr_core.h").read_text()
    fw = int(re.search(r"#define SEAGR_FW_VERSION 0x([0-9A-Fa-f]{4})u", header).group(1), 16)
    assert f"This firmware sends 0x{fw:04X} ({fw >> 8}.{fw & 0xFF})" in WORDS
    assert f"`proto_version`: {SCHEMA['frame']['version']} " in WORDS
    caps = dict(enum_rows("capability"))
    for name, bit in caps.items():
        assert f"`{name}` ({bit})" in WORDS, name
    default_caps = caps["eeprom_config"]
    assert f"A board with defaults therefore says {default_caps}, `seagr-fwsim` {default_caps | caps['simulator']}." in WORDS


def test_the_simulated_board_says_hello_as_the_document_states(sim):
    caps = dict(enum_rows("capability"))
    states = re.search(r"A board with defaults therefore says (\d+), `seagr-fwsim` (\d+)\.", WORDS)
    fw = re.search(r"This firmware sends 0x([0-9A-F]{4})", WORDS)
    start = len(sim.frames)
    sim.command(P.HelloReq(), 10)
    (hello,) = sim.of_type(P.Hello, start)
    assert hello.capabilities == int(states.group(2)) == caps["eeprom_config"] | caps["simulator"]
    assert hello.fw_version == int(fw.group(1), 16)
    assert (hello.proto_version, hello.schema_hash, hello.culture_count) == (1, P.SCHEMA_HASH, len(CULTURES["culture"]))
    sim.command(P.ConfigSet(P.ConfigKey.BASE_FITTED, 0, 1))
    start = len(sim.frames)
    sim.command(P.HelloReq(), 10)
    (hello,) = sim.of_type(P.Hello, start)
    assert hello.capabilities == int(states.group(2)) | caps["base_drive"]


def test_every_name_of_the_definition_is_explained_in_the_prose():
    for m in SCHEMA["message"]:
        assert m["name"].upper() in PROSE, m["name"]
    for enum in ("event_kind", "nack_reason", "status_flag", "stop_reason", "resume_reason", "fallback_reason",
                 "sensor_fault_kind", "config_key"):
        for name, _value in enum_rows(enum):
            assert f"`{name}`" in WORDS, f"{enum} {name}"
    events = [ticked(cells[0])[0] for cells in table_after(PROSE, "| event | sent when |") if ticked(cells[0])]
    assert events == [name for name, _v in enum_rows("event_kind")]
    commands = {w for cells in table_after(PROSE, "| command | while saving |") for w in re.findall(r"[A-Z_]{4,}", cells[0])}
    assert commands == {m["name"].upper() for m in SCHEMA["message"] if m["from"] in ("host", "both")}


def test_values_quoted_in_the_prose_match_the_definition():
    known = SCHEMA["timing"] | SCHEMA["limits"] | {c["name"]: c["default"] for c in SCHEMA["config"] if not c.get("per_servo")}
    quoted = re.findall(r"`(\w+)`(?: \(|, )(\d+)(?=[ )])", WORDS)
    checked = {name for name, _n in quoted if name in known}
    for name, number in quoted:
        if name in known:
            assert int(number) == known[name], f"PROSE quotes {name} as {number}, seagr.toml has {known[name]}"
    assert checked >= set(SCHEMA["timing"]) | {"estop_debounce_ms", "estop_release_ms", "estop_auto_resume_ms",
                                                 "estop_wiring_glitches", "estop_wiring_window_ms", "estop_wiring_hold_ms"}


# --- the rules between configuration keys, stated in the document, against the real core -------------------------------

def doc_rules() -> list[tuple[str, bool]]:
    """(Python expression, per servo) of each row of the document's rule table."""
    rules = []
    for rule, scope in table_after(PROSE, "| rule | checked |"):
        expression = rule.replace("`", "")
        assert re.fullmatch(r"[a-z0-9_]+( (\+|-|<|<=|!=) [a-z0-9_]+)+", expression), f"not a rule: {rule}"
        assert scope in ("once", "for each servo"), scope
        rules.append((expression, scope == "for each servo"))
    return rules


def rules_hold(values: dict, rules: list[tuple[str, bool]]) -> bool:
    """Whether configuration values (name -> value, per-servo keys name -> list) keep every rule."""
    plain = {k: v for k, v in values.items() if not isinstance(v, list)} | SCHEMA["limits"]
    for expression, per_servo in rules:
        for servo in range(len(SERVOS)) if per_servo else [None]:
            scope = plain | ({k: v[servo] for k, v in values.items() if isinstance(v, list)} if per_servo else {})
            if not eval(expression, {"__builtins__": {}}, scope):
                return False
    return True


def test_rule_table_names_only_keys_and_limits():
    names = {c["name"] for c in SCHEMA["config"]} | set(SCHEMA["limits"])
    for expression, per_servo in doc_rules():
        used = set(re.findall(r"[a-z_][a-z0-9_]*", expression))
        assert used <= names, expression
        assert per_servo == any(n.startswith("servo_") for n in used), expression


@pytest.mark.sim_world(distance_mm=4200)  # beyond every d_max: the gate stays at rest (idle or fault)
def test_config_set_refuses_exactly_what_the_document_says(sim):
    """Every CONFIG_SET the document's ranges and rules accept is ACKed by the core, every other one NACKed bad_value:
    the values at and around each range's ends, the rules' edges next to the values held, then a seeded random walk."""
    rules = doc_rules()
    spec = {c["name"]: c for c in SCHEMA["config"]}
    values = {c["name"]: (list(c["default"]) if isinstance(c["default"], list) else [c["default"]] * len(SERVOS))
              if c.get("per_servo") else c["default"] for c in SCHEMA["config"]}
    mismatches = []

    def attempt(name: str, index: int, value: int) -> bool:
        c = spec[name]
        trial = {k: (list(v) if isinstance(v, list) else v) for k, v in values.items()}
        if c.get("per_servo"):
            trial[name][index] = value
        else:
            trial[name] = value
        expect = c["min"] <= value <= c["max"] and rules_hold(trial, rules)
        start = len(sim.frames)
        seq = sim.send(P.ConfigSet(c["id"], index, value))
        sim.run_until(lambda: sim.answer_to(seq, P.ConfigSet.ID, start), 50, step_ms=1, heartbeat_ms=None)
        (answer,) = sim.answer_to(seq, P.ConfigSet.ID, start)
        got = isinstance(answer, P.Ack)
        if not got:
            assert answer.reason == P.NackReason.BAD_VALUE, (name, index, value, answer)
        if got != expect:
            mismatches.append((name, index, value, "ACK" if got else "NACK"))
        if got:
            values.clear()
            values.update(trial)
        return got

    def edges(name: str, index: int) -> set[int]:
        c = spec[name]
        held = [v[index] if isinstance(v, list) else v for v in values.values()] + list(SCHEMA["limits"].values())
        near = {c["min"], c["max"], *held, *(a - b for a in held for b in held), *(a + b for a in held for b in held)}
        return {v + d for v in near for d in (-1, 0, 1) if c["min"] - 1 <= v + d <= c["max"] + 1}

    for name, c in spec.items():
        for index in ([0, len(SERVOS) - 1] if c.get("per_servo") else [0]):
            for value in sorted(edges(name, index)):
                before = values[name][index] if c.get("per_servo") else values[name]
                if attempt(name, index, value) and value != before:
                    assert attempt(name, index, before), (name, index, before)  # back to the values held
    rng = random.Random(20)
    for _ in range(400):
        name = rng.choice(list(spec))
        index = rng.randrange(len(SERVOS)) if spec[name].get("per_servo") else 0
        attempt(name, index, rng.choice(sorted(edges(name, index))))
    sim.advance_ms(5)
    assert not mismatches, f"{len(mismatches)} answers differ from PROTOCOL.md's ranges and rules, e.g. {mismatches[:5]}"
