import errno
import socket

import pytest

from companion.cli_errors import (BAD_INPUT, BadInput, check_output_dir, check_port, check_writable,
                                  describe_os_error, report_bad_input)
from companion.config import ConfigError


def test_that_bad_input_is_reported_as_one_line_and_exit_code_2(capsys):
    try:
        raise ConfigError("a.toml", "vessel[0].hull_radius_m", "a value\nin [0, 3.5]")
    except BAD_INPUT as exc:
        assert report_bad_input("prog", exc) == 2
    assert capsys.readouterr().err == "prog: error: a.toml: vessel[0].hull_radius_m: expected a value in [0, 3.5]\n"
    assert report_bad_input("prog", BadInput("70000: expected a port"), doing="--port") == 2
    assert capsys.readouterr().err == "prog: error: --port: 70000: expected a port\n"


def test_that_a_port_in_use_names_what_was_being_done():
    busy = socket.create_server(("127.0.0.1", 0))
    try:
        with pytest.raises(OSError) as e:
            socket.create_server(("127.0.0.1", busy.getsockname()[1]))
    finally:
        busy.close()
    text = describe_os_error(e.value, "--port: tcp 127.0.0.1:1")
    assert e.value.errno == errno.EADDRINUSE
    assert "in use" in text and "127.0.0.1" in text and "another sim_bridge" in text


def test_that_an_os_error_on_a_file_names_the_file():
    with pytest.raises(OSError) as e:
        open("/no/such/dir/x.json", "w")
    assert describe_os_error(e.value) == "/no/such/dir/x.json: No such file or directory"


def test_that_outputs_are_checked_before_anything_runs(tmp_path):
    check_writable(tmp_path / "stats.json", "--stats")
    check_writable(None, "--stats")
    with pytest.raises(BadInput, match="directory .* does not exist"):
        check_writable(tmp_path / "no" / "stats.json", "--stats")
    with pytest.raises(BadInput, match="is a directory"):
        check_writable(tmp_path, "--stats")
    check_output_dir(tmp_path / "new" / "deeper", "--out")
    (tmp_path / "file").write_text("x")
    with pytest.raises(BadInput, match="exists and is not a directory"):
        check_output_dir(tmp_path / "file", "--out")
    with pytest.raises(BadInput, match="is not a directory"):
        check_output_dir(tmp_path / "file" / "sub", "--out")


def test_that_port_numbers_are_checked():
    check_port(0, "--port")
    check_port(65535, "--port")
    with pytest.raises(BadInput, match="70000: expected a port number"):
        check_port(70000, "--port")
    for just_out in (65536, -1):      # a port is 16 bits: 0-65535
        with pytest.raises(BadInput, match=f"--port {just_out}: expected a port number in 0-65535"):
            check_port(just_out, "--port")
