"""A payload file is read once and bounded, and its YAML composed with 1.2 numbers within limits."""
from __future__ import annotations

import os
import threading

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avis.config import ConfigError, default_config_path, load_payload, parse_payload
from avis.config.safe_read import MAX_DEPTH, MAX_FILE_BYTES, read_bounded

DEFAULT_TEXT = default_config_path().read_text()


def _with(old: str, new: str) -> str:
    assert old in DEFAULT_TEXT
    return DEFAULT_TEXT.replace(old, new, 1)


def test_a_device_that_never_ends_is_refused_without_reading_it():
    with pytest.raises(ConfigError, match="/dev/zero: is a device: a payload must be a regular file"):
        load_payload("/dev/zero")


def test_a_fifo_without_a_writer_is_refused_at_once(tmp_path):
    fifo = tmp_path / "payload.yaml"
    os.mkfifo(fifo)
    done = threading.Event()
    errors: list[Exception] = []

    def load():
        try:
            load_payload(fifo)
        except ConfigError as exc:
            errors.append(exc)
        done.set()

    threading.Thread(target=load, daemon=True).start()
    assert done.wait(10.0), "opening a FIFO blocked the loader"
    assert "is a FIFO" in str(errors[0])


def test_directories_and_missing_files_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="is a directory"):
        load_payload(tmp_path)
    with pytest.raises(ConfigError, match="cannot read file: No such file"):
        load_payload(tmp_path / "none.yaml")


def test_a_file_over_the_size_limit_is_refused(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_text(DEFAULT_TEXT + "#" * MAX_FILE_BYTES + "\n")
    with pytest.raises(ConfigError, match=f"bytes; a payload file may be at most {MAX_FILE_BYTES} bytes"):
        load_payload(big)
    assert read_bounded(default_config_path()) == default_config_path().read_bytes()


def test_the_config_keeps_the_text_it_was_validated_from(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(DEFAULT_TEXT)
    cfg = load_payload(path)
    path.write_text(_with("mass_kg: 19.274", "mass_kg: 1.0"))  # changed after the check
    assert cfg.text == DEFAULT_TEXT and parse_payload(cfg.text, cfg.path).table.mass_kg == 19.274


def test_sexagesimal_is_text_not_a_number():
    """YAML 1.1 reads 19:30 as 1170; YAML 1.2 and any reader take it as text: refused."""
    with pytest.raises(ConfigError, match=r":12: key 'mass.mass_kg': must be a number, got str '19:30'"):
        parse_payload(_with("mass_kg: 19.274", "mass_kg: 19:30"), "p.yaml")


def test_yaml12_integers_and_booleans():
    cfg = parse_payload(DEFAULT_TEXT + "runtime:\n  rt_priority: 010\n  realtime: false\n", "p.yaml")
    assert cfg.section("runtime")["rt_priority"] == 10  # decimal, not octal eight
    with pytest.raises(ConfigError, match="realtime': must be true or false, got 'off'"):
        parse_payload(DEFAULT_TEXT + "runtime:\n  realtime: off\n", "p.yaml")
    assert parse_payload(_with("mass_kg: 19.274", "mass_kg: 1.9274e1"), "p.yaml").table.mass_kg == 19.274


def test_a_5000_digit_integer_is_a_config_error_not_a_traceback():
    with pytest.raises(ConfigError, match="mass.mass_kg': is not a usable value: a number longer than"):
        parse_payload(_with("mass_kg: 19.274", "mass_kg: " + "9" * 5000), "p.yaml")


def test_deep_nesting_is_refused_before_composing():
    deep = "[" * 10000 + "]" * 10000
    with pytest.raises(ConfigError, match=f"nests deeper than {MAX_DEPTH} levels"):
        parse_payload(DEFAULT_TEXT + "description: " + deep + "\n", "p.yaml")
    with pytest.raises(ConfigError, match="nests deeper"):
        parse_payload("a:\n" + "".join("  " * i + f"k{i}:\n" for i in range(1, 40)), "p.yaml")


_line = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=40)


@settings(max_examples=150, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(index=st.integers(0, DEFAULT_TEXT.count("\n")), line=_line, tail=st.text(max_size=200))
def test_fuzz_the_loader_refuses_with_config_errors_only(index, line, tail):
    """Any text, or the default file with one line replaced: a PayloadConfig or a ConfigError."""
    lines = DEFAULT_TEXT.split("\n")
    lines[index] = line
    for text in ("\n".join(lines), tail):
        try:
            parse_payload(text, "fuzz.yaml")
        except ConfigError as exc:
            assert str(exc).startswith("fuzz.yaml")
