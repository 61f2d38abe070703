"""The error hierarchy: an InputError is one line, whatever message it is given."""

from pipeline.core.errors import ConfigError, InputError


def test_input_error_is_one_line():
    exc = InputError("a/b.tif", "unreadable (first line:\n- detail one\n  - detail two)")
    assert str(exc) == "a/b.tif: unreadable (first line: - detail one - detail two)"
    assert exc.path == "a/b.tif"
    assert "\n" not in exc.problem


def test_config_error_without_path():
    exc = ConfigError(None, "detect.x: unknown key")
    assert str(exc) == "detect.x: unknown key"
    assert exc.path is None
