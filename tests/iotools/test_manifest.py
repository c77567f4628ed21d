"""dataset.toml parsing: defaults, types, unknown keys as warnings, errors with their line."""

import pytest

from pipelines.errors import InputError
from pipelines.iotools import Manifest, parse_manifest


def test_minimal_manifest_fills_defaults() -> None:
    manifest, warnings = parse_manifest(b'[dataset]\nid = "lab-2026-12-01"\n')
    assert manifest == Manifest(dataset_id="lab-2026-12-01")
    assert (manifest.pivot_mm, manifest.bins, manifest.epsilon_mm) == ((0.0, 0.0, 0.0), 20, None)
    assert warnings == []


def test_full_manifest() -> None:
    text = (
        '[dataset]\nid = "a.b_c-1"\ndescription = "free"\n[hexapod]\npivot_mm = [1, 2.5, -3]\n'
        '[calibration]\nbins = 7\nepsilon_mm = 0\n[monitoring]\nbaseline_stage = "Prewrite"\n'
    )
    manifest, _ = parse_manifest(text.encode())
    assert manifest == Manifest("a.b_c-1", "free", (1.0, 2.5, -3.0), 7, 0.0, "Prewrite")


def test_unknown_keys_warn() -> None:
    text = b'[dataset]\nid = "x"\ncolour = "red"\n[extra]\na = 1\n'
    _, warnings = parse_manifest(text)
    assert warnings == [
        "dataset.toml: unknown section [extra] ignored",
        "dataset.toml: unknown key [dataset] colour ignored",
    ]


def test_unparsable_toml_names_its_line() -> None:
    with pytest.raises(InputError, match=r"^file dataset\.toml, line 3: not valid TOML: "):
        parse_manifest(b'[dataset]\nid = "x"\nbins = = 3\n')


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[dataset]\n", r"\[dataset\] id is required"),
        (
            '[dataset]\nid = "a b"\n',
            r"\[dataset\] id has characters outside A-Z a-z 0-9 \. _ - \(' '\) "
            r"\(rule: 1–237 characters of A-Z a-z 0-9 \. _ -, not starting or ending with a dot\), "
            r"got 'a b'",
        ),
        ("[dataset]\nid = 3\n", r"\[dataset\] id must be text, got int \(rule: .*\), got 3"),
        ('[dataset]\nid = ".."\n', r"\[dataset\] id names the folder itself or its parent .*"),
        ('[dataset]\nid = "."\n', r"\[dataset\] id names the folder itself or its parent .*"),
        ('[dataset]\nid = "x."\n', r"\[dataset\] id starts or ends with a dot .*"),
        ('[dataset]\nid = " x"\n', r"\[dataset\] id has characters outside .*\(' '\).*"),
        ('[dataset]\nid = "a/b"\n', r"\[dataset\] id has characters outside .*\('/'\).*"),
        ('[dataset]\nid = "a\\\\b"\n', r"\[dataset\] id has characters outside .* \('\\\\'\) .*"),
        ('[dataset]\nid = "a\\u0000b"\n', r"\[dataset\] id has characters outside .*\('\\x00'\).*"),
        ('[dataset]\nid = "a\\u0007b"\n', r"\[dataset\] id has characters outside .*\('\\x07'\).*"),
        ('[dataset]\nid = "Bühne"\n', r"\[dataset\] id has characters outside .*\('ü'\).*"),
        ('[dataset]\nid = ""\n', r"\[dataset\] id is empty .*"),
        (
            f'[dataset]\nid = "{"a" * 238}"\n',
            r"\[dataset\] id is 238 characters long: at most 237 fit a folder name with the "
            r"temporary suffix \(255 − 18\) .*",
        ),
        (
            f'[dataset]\nid = "x"\ndescription = "{"d" * 10_001}"\n',
            r"\[dataset\] description is 10001 characters long: at most 10000 are allowed",
        ),
        (
            '[dataset]\nid = "x"\n[hexapod]\npivot_mm = [0, 0]\n',
            r"\[hexapod\] pivot_mm must be 3 finite numbers \[mm\], got \[0, 0\]",
        ),
        (
            '[dataset]\nid = "x"\n[hexapod]\npivot_mm = [0, 0, nan]\n',
            r"\[hexapod\] pivot_mm must be 3 finite numbers \[mm\], got \[0, 0, nan\]",
        ),
        (
            '[dataset]\nid = "x"\n[calibration]\nbins = 0\n',
            r"\[calibration\] bins must be from 1 to 10000, got 0",
        ),
        (
            '[dataset]\nid = "x"\n[calibration]\nbins = 2.5\n',
            r"\[calibration\] bins must be a whole number from 1 to 10000, got 2\.5",
        ),
        (
            '[dataset]\nid = "x"\n[calibration]\nbins = true\n',
            r"\[calibration\] bins must be a whole number from 1 to 10000, got True",
        ),
        (
            '[dataset]\nid = "x"\n[calibration]\nepsilon_mm = -0.1\n',
            r"\[calibration\] epsilon_mm must be a finite number ≥ 0 \[mm\], got -0\.1",
        ),
        (
            '[dataset]\nid = "x"\n[monitoring]\nbaseline_stage = 1\n',
            r"\[monitoring\] baseline_stage must be a stage name, got 1",
        ),
        (
            '[dataset]\nid = "x"\n[calibration]\nbins = 1_000_000_000\n',
            r"\[calibration\] bins must be from 1 to 10000, got 1000000000",
        ),
        (
            '[dataset]\nid = "x"\n[calibration]\nbins = -3\n',
            r"\[calibration\] bins must be from 1 to 10000, got -3",
        ),
        (
            '[dataset]\nid = "x"\n[calibration]\nepsilon_mm = nan\n',
            r"\[calibration\] epsilon_mm must be a finite number ≥ 0 \[mm\], got nan",
        ),
        (
            f'[dataset]\nid = "x"\n[monitoring]\nbaseline_stage = "{"s" * 10_001}"\n',
            r"\[monitoring\] baseline_stage is 10001 characters long: at most 10000 are allowed",
        ),
        ("dataset = 1\n", r"\[dataset\] must be a table, got 1"),
    ],
)
def test_bad_settings(text: str, message: str) -> None:
    with pytest.raises(InputError, match=rf"^file dataset\.toml: {message}$"):
        parse_manifest(text.encode())
