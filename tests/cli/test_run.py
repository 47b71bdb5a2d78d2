"""``avis run`` options that are refused before anything starts."""
from __future__ import annotations

import pytest

from avis.cli.main import main


def test_a_bad_rotation_or_format_is_refused_before_the_daemon_starts(capsys, tmp_path):
    assert main(["run", "--no-socket", "--record", str(tmp_path), "--rotate-s", "0"]) == 2
    assert "--rotate-s must be > 0 s, got 0.0" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing was recorded
    with pytest.raises(SystemExit) as exc:
        main(["run", "--no-socket", "--format", "mat"])
    assert exc.value.code == 2
    assert "invalid choice: 'mat'" in capsys.readouterr().err
