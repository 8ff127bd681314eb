"""``bmi-tune --output-degree``: a bad degree is rejected before any work, naming the option."""

import pytest

from bmi_tuner.cli import main


@pytest.mark.parametrize("degree", ["-1", "99"])
def test_bad_output_degree_is_rejected_naming_the_option(degree, capsys, tmp_path):
    assert main(["--output-degree", degree, "--out", str(tmp_path / "g.yaml")]) == 2
    err = capsys.readouterr().err
    assert "--output-degree" in err and "must be in [0, 8]" in err
    assert not (tmp_path / "g.yaml").exists()
