"""`diffav` on bad input: exit 2, one line `diffav: error: ...` naming the problem and the file,
no traceback, and nothing half-written in the output folder. Plus a few good runs of the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from diffav.cli.main import main

DIFFAV = Path(sys.executable).with_name("diffav")


def write_uv_quad(folder: Path, name: str = "quad") -> Path:
    """A textured OBJ + MTL + PNG unit quad facing +Z."""
    from PIL import Image

    Image.fromarray(np.full((4, 4, 3), (180, 120, 60), np.uint8)).save(folder / f"{name}.png")
    (folder / f"{name}.mtl").write_text(f"newmtl m\nKd 1 1 1\nmap_Kd {name}.png\n")
    (folder / f"{name}.obj").write_text(
        f"mtllib {name}.mtl\nusemtl m\n"
        "v -0.5 -0.5 0\nv 0.5 -0.5 0\nv 0.5 0.5 0\nv -0.5 0.5 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
    )
    return folder / f"{name}.obj"


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """Good and bad inputs, written once."""
    import trimesh
    from PIL import Image

    d = tmp_path_factory.mktemp("inputs")
    rng = np.random.default_rng(0)
    f = {}
    trimesh.creation.box().export(d / "box.ply")  # a good mesh without uv
    f["box"] = d / "box.ply"
    f["quad"] = write_uv_quad(d)
    for suffix in ("obj", "ply", "glb"):
        p = d / f"random.{suffix}"
        p.write_bytes(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
        f[f"random_{suffix}"] = p
    f["garbage_obj"] = d / "garbage.obj"
    f["garbage_obj"].write_text("this is not\nan obj file at all\n")
    f["points_obj"] = d / "points.obj"
    f["points_obj"].write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n")
    f["points_ply"] = d / "points.ply"
    trimesh.PointCloud(rng.random((20, 3))).export(f["points_ply"])
    f["nan_obj"] = d / "nan.obj"
    f["nan_obj"].write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    f["text_png"] = d / "tex.png"
    f["text_png"].write_text("I am not an image\n")
    f["good_png"] = d / "good.png"
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(f["good_png"])
    f["bad_cam"] = d / "cam.json"
    f["bad_cam"].write_text('{"K": [[1, 0, 0], [0, 1, 0]], "R": ')
    f["not_a_cam"] = d / "notcam.json"
    f["not_a_cam"].write_text('{"hello": 1}')
    f["a_file"] = d / "a_file"
    f["a_file"].write_text("a regular file\n")
    return f


def _run(capsys, argv: list[str]) -> tuple[int, str, str]:
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _assert_clean_error(rc: int, err: str, *needles: str) -> None:
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("diffav: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, lines[0])


def _assert_nothing_written(out: Path) -> None:
    if not out.exists():
        return
    left = [p for p in out.rglob("*") if p.is_file()]
    assert not left, f"files left in {out}: {left}"


SMALL = ["--res", "16", "--spp", "1", "--views", "2", "--no-progress"]

# (case id, argv after "render" with {name} placeholders, substrings the one-line error must hold)
BAD_INPUTS = [
    ("missing-mesh", ["{dir}/nope.obj"], ["nope.obj", "not found"]),
    ("random-obj", ["{random_obj}"], ["random.obj", "no triangle mesh"]),
    ("random-ply", ["{random_ply}"], ["random.ply", "not a readable mesh"]),
    ("random-glb", ["{random_glb}"], ["random.glb", "not a readable mesh"]),
    ("garbage-obj", ["{garbage_obj}"], ["garbage.obj", "no triangle mesh"]),
    ("points-obj", ["{points_obj}"], ["points.obj", "no triangle mesh"]),
    ("points-ply", ["{points_ply}"], ["points.ply", "no triangle mesh"]),
    ("nan-obj", ["{nan_obj}"], ["nan.obj", "NaN"]),
    ("texture-not-image", ["{quad}", "--texture", "{text_png}"], ["tex.png", "not a readable image"]),
    ("texture-missing", ["{quad}", "--texture", "{dir}/nope.png"], ["nope.png", "not found"]),
    ("texture-without-uv", ["{box}", "--texture", "{good_png}"], ["box.ply", "uv"]),
    ("texture-without-mesh", ["--texture", "{good_png}"], ["--texture needs a MESH"]),
    ("labels-not-image", ["{quad}", "--labels", "{text_png}"], ["tex.png", "label image"]),
    ("labels-without-uv", ["{box}", "--labels", "{good_png}"], ["--labels", "uv"]),
    ("unknown-pass", ["{box}", "--passes", "rgb,foo"], ["foo", "unknown pass"]),
    ("no-pass", ["{box}", "--passes", ","], ["no passes"]),
    ("res-0", ["{box}", "--res", "0"], ["--res", "positive"]),
    ("res-negative", ["{box}", "--res", "-5"], ["--res", "-5"]),
    ("spp-0", ["{box}", "--spp", "0"], ["--spp", "positive"]),
    ("views-0", ["{box}", "--views", "0"], ["--views", "positive"]),
    ("fps-0", ["{box}", "--fps", "0"], ["--fps"]),
    ("fov-180", ["{box}", "--fov", "180"], ["--fov"]),
    ("out-under-a-file", ["{box}", "--out", "{a_file}/sub"], ["a_file", "cannot be written"]),
    ("out-is-a-file", ["{box}", "--out", "{a_file}"], ["a_file", "cannot be written"]),
    ("camera-rig-no-file", ["{box}", "--rig", "camera"], ["--camera"]),
    ("camera-rig-corrupt", ["{box}", "--rig", "camera", "--camera", "{bad_cam}"], ["cam.json", "camera JSON"]),
    ("camera-rig-not-camera", ["{box}", "--rig", "camera", "--camera", "{not_a_cam}"], ["notcam.json", "K, R, t"]),
    ("camera-rig-missing", ["{box}", "--rig", "camera", "--camera", "{dir}/nope.json"], ["nope.json", "not found"]),
    ("camera-without-rig", ["{box}", "--camera", "{bad_cam}"], ["--camera", "rig"]),
    ("background-bad", ["{box}", "--background", "1,2"], ["background", "1,2"]),
    ("background-missing", ["{box}", "--background", "{dir}/nope.png"], ["nope.png", "not found"]),
    ("preset-missing", ["{box}", "--preset", "nope"], ["nope", "preset"]),
]


@pytest.mark.parametrize("case, args, needles", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_one_line_error(capsys, files, tmp_path, case, args, needles):
    names = {k: str(v) for k, v in files.items()} | {"dir": str(tmp_path)}
    out = tmp_path / "out"
    # the defaults first: a case's own --res/--out (given later) wins
    argv = ["render", *SMALL, "--out", str(out), *(a.format(**names) for a in args)]
    rc, stdout, err = _run(capsys, argv)
    _assert_clean_error(rc, err, *needles)
    assert stdout == ""
    _assert_nothing_written(out)
    assert not out.exists(), "the output folder is only created once the inputs are good"
    assert files["a_file"].read_text() == "a regular file\n"


def test_options_are_checked_before_the_mesh_is_read(capsys, files, tmp_path):
    """A bad option on a corrupt mesh reports the option: no mesh was parsed yet."""
    rc, _, err = _run(capsys, ["render", str(files["random_glb"]), "--res", "0", "--out", str(tmp_path / "o")])
    _assert_clean_error(rc, err, "--res")
    rc, _, err = _run(capsys, ["render", str(files["random_glb"]), "--rig", "camera", "--out", str(tmp_path / "o")])
    _assert_clean_error(rc, err, "--camera")
    rc, _, err = _run(capsys, ["render", str(files["random_glb"]), "--texture", str(files["text_png"]),
                               "--out", str(tmp_path / "o")])
    _assert_clean_error(rc, err, "tex.png")


def test_mp4_without_imageio_ffmpeg(capsys, files, tmp_path):
    pytest.importorskip("imageio")
    try:
        import imageio_ffmpeg  # noqa: F401

        pytest.skip("imageio-ffmpeg is installed")
    except ImportError:
        pass
    out = tmp_path / "o"
    rc, _, err = _run(capsys, ["render", str(files["box"]), "--animation", "mp4", "--out", str(out), *SMALL])
    _assert_clean_error(rc, err, "pip install", "imageio")
    assert not out.exists()


def test_unparseable_option_exits_2(capsys, files):
    rc = main(["render", str(files["box"]), "--rig", "nope"])
    cap = capsys.readouterr()
    assert rc == 2 and "Traceback" not in cap.err


def test_help_exits_0(capsys):
    assert main(["render", "--help"]) == 0
    assert "MESH" in capsys.readouterr().out


# ---------------------------------------------------------------------------------------------
# Good runs


def test_render_mesh_positional_anywhere(capsys, files, tmp_path):
    out = tmp_path / "o"
    rc, stdout, err = _run(capsys, ["render", "--out", str(out), "--rig", "orbit", *SMALL, "--passes", "mask",
                                    str(files["quad"])])
    assert rc == 0, err
    assert "rendered 2 view(s), skipped 0" in stdout
    assert (out / "views" / "view_001.exr").is_file() and (out / "turntable.gif").is_file()
    # the older --mesh spelling still works, and a rerun resumes
    rc, stdout, err = _run(capsys, ["render", "--mesh", str(files["quad"]), "--out", str(out), "--rig", "orbit",
                                    *SMALL, "--passes", "mask"])
    assert rc == 0, err
    assert "rendered 0 view(s), skipped 2" in stdout
    summary = json.loads((out / "render.json").read_text())
    assert summary["config"]["mesh"] == str(files["quad"])
    assert not list(out.rglob("*.tmp*"))


def test_output_files_are_not_private(capsys, files, tmp_path):
    """Atomic writes go through mkstemp (mode 0600); the results get the usual 0666 & ~umask."""
    out = tmp_path / "o"
    old = os.umask(0o022)
    try:
        assert main(["render", str(files["box"]), "--out", str(out), *SMALL, "--passes", "mask"]) == 0
    finally:
        os.umask(old)
    capsys.readouterr()
    for p in (out / "render.json", out / "views" / "view_000.exr", out / "cameras" / "view_000.json"):
        assert p.stat().st_mode & 0o777 == 0o644, p


# ---------------------------------------------------------------------------------------------
# The real executable


def _subprocess(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run([str(DIFFAV), *args], check=False, cwd=cwd, capture_output=True, text=True, timeout=120, env=env)


@pytest.mark.skipif(not DIFFAV.is_file(), reason="the diffav script is not installed in this environment")
def test_executable_corrupt_mesh_no_traceback(files, tmp_path):
    out = tmp_path / "o"
    p = _subprocess(["render", str(files["random_ply"]), "--out", str(out), *SMALL], tmp_path)
    _assert_clean_error(p.returncode, p.stderr, "random.ply", "not a readable mesh")
    assert p.stdout == ""
    assert not out.exists()


@pytest.mark.skipif(not DIFFAV.is_file(), reason="the diffav script is not installed in this environment")
def test_executable_bad_texture_and_bad_res_no_traceback(files, tmp_path):
    for args, needle in (
        (["--texture", str(files["text_png"])], "tex.png"),
        (["--res", "0"], "--res"),
        (["--out", str(files["a_file"] / "x")], "a_file"),
    ):
        p = _subprocess(["render", str(files["quad"]), "--out", str(tmp_path / "o"), *args, "--no-progress"], tmp_path)
        _assert_clean_error(p.returncode, p.stderr, needle)
        assert not (tmp_path / "o").exists()


def test_console_script_fast_exit_keeps_output_and_exit_code(tmp_path):
    """The console script leaves through os._exit (no interpreter teardown): what the command
    printed into a pipe (block-buffered) must still arrive whole, and the exit code must be main's."""
    import tomllib

    scripts = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["diffav"] == "diffav.cli.main:entry"
    code = "import sys; from diffav.cli.main import entry; sys.argv = ['diffav', *sys.argv[1:]]; entry()"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # a pipe buffers, as for users
    ok = subprocess.run([sys.executable, "-c", code, "info", "--no-body"], capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
    assert ok.returncode == 0 and ok.stdout.startswith("mitsuba variant:") and ok.stdout.endswith("\n")
    bad = subprocess.run([sys.executable, "-c", code, "render", "--res", "0", "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
    _assert_clean_error(bad.returncode, bad.stderr, "--res")


def test_interrupt_and_os_errors_are_one_line(capsys, monkeypatch, files, tmp_path):
    import diffav.render_job as job_mod

    def interrupted(cfg):
        raise KeyboardInterrupt

    def disk_full(cfg):
        raise OSError(28, "No space left on device", str(tmp_path / "o" / "views" / "view_000.exr"))

    monkeypatch.setattr(job_mod, "run_render", interrupted)
    rc, _, err = _run(capsys, ["render", str(files["box"]), "--out", str(tmp_path / "o")])
    assert rc == 130 and len(err.strip().splitlines()) == 1 and "resume" in err
    monkeypatch.setattr(job_mod, "run_render", disk_full)
    rc, _, err = _run(capsys, ["render", str(files["box"]), "--out", str(tmp_path / "o")])
    assert rc == 1 and err.strip().splitlines() == [
        f"diffav: error: {tmp_path / 'o' / 'views' / 'view_000.exr'}: No space left on device"
    ]


def test_demo_validates_too(capsys, tmp_path):
    rc, _, err = _run(capsys, ["demo", "--views", "0", "--out", str(tmp_path / "d")])
    _assert_clean_error(rc, err, "--views")
    assert not (tmp_path / "d").exists()


def test_obj_with_missing_material_or_texture_names_it(tmp_path, capsys):
    """trimesh would quietly substitute a grey 2x2 image; diffav says what is missing."""
    from diffav.cli.main import main

    obj = tmp_path / "m.obj"
    obj.write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl a\nf 1/1 2/2 3/3\n")
    assert main(["render", str(obj), "--out", str(tmp_path / "o1"), "--res", "16", "--views", "1"]) == 2
    assert "material library 'm.mtl' is missing" in capsys.readouterr().err
    (tmp_path / "m.mtl").write_text("newmtl a\nmap_Kd gone.png\n")
    assert main(["render", str(obj), "--out", str(tmp_path / "o2"), "--res", "16", "--views", "1"]) == 2
    assert "texture 'gone.png' is missing" in capsys.readouterr().err


def test_subcommand_help_shows_the_summary_not_the_attribute_list(capsys):
    """``diffav demo --help`` opens with the command's summary; each field is explained once,
    in its option, not again in a pasted "Attributes:" block."""
    assert main(["demo", "--help"]) == 0
    out = capsys.readouterr().out
    assert "Photo -> avatar on a synthetic person" in out and "--seed" in out
    assert "Attributes:" not in out


def test_train_takes_a_stage_or_a_preset_name(capsys, tmp_path):
    """``diffav train texture-tiny``: a preset name picks its stage (the presets are package code,
    so this works from an installed wheel); a preset of another stage is refused in one line."""
    from diffav.cli.main import main

    none = str(tmp_path / "none")
    assert main(["train", "texture-tiny", "--data", none, "--out", str(tmp_path)]) == 2
    assert "no dataset manifest" in capsys.readouterr().err  # got past the preset, to the data
    assert main(["train", "texture-tiny", "--data", none, "--out", str(tmp_path), "--config", "segmentation-tiny"]) == 2
    assert "trains the segmentation stage, not texture" in capsys.readouterr().err
    # train/train_length.py's, not a completion stage
    assert main(["train", "length", "--data", none, "--out", str(tmp_path)]) == 2
    assert "train/train_length.py" in capsys.readouterr().err
    assert main(["train", "textur", "--data", none, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown training preset 'textur'" in err[0] and "texture-tiny" in err[0]


def test_train_preset_fields_are_options(capsys, tmp_path, monkeypatch):
    """Every TrainConfig field is an option defaulting to the preset's value; the library gets
    a plain TrainConfig; the stage is the preset's; the old --set still works, with a warning."""
    from diffav.cli.main import main
    from diffav.completion import training
    from diffav.completion.presets import preset

    got = []
    monkeypatch.setattr(training, "train_stage", lambda cfg, data, out, progress: got.append((cfg, data, out, progress)) or
                        {"stage": cfg.stage, "steps": cfg.steps, "wall_time_s": 0.0, "losses": {}})
    d, o = str(tmp_path / "d"), str(tmp_path / "o")
    assert main(["train", "texture-tiny", "--data", d, "--out", o, "--steps", "7", "--weights.dssim", "0", "--no-progress"]) == 0
    cfg, data, out, progress = got.pop()
    assert type(cfg) is training.TrainConfig and (data, out, progress) == (d, o, False)
    assert cfg == training.replace(preset("texture-tiny"), steps=7, weights=training.replace(preset("texture-tiny").weights, dssim=0.0))
    capsys.readouterr()
    assert main(["train", "texture-tiny", "--data", d, "--out", o, "--stage", "segmentation"]) == 2  # not an option
    assert not got
    capsys.readouterr()
    assert main(["train", "segmentation", "--data", d, "--out", o, "--set", "batch_size=3", "--set", "betas=(0.0, 0.99)"]) == 0
    cfg = got.pop()[0]
    assert (cfg.stage, cfg.batch_size, cfg.betas, cfg.width) == ("segmentation", 3, (0.0, 0.99), preset("segmentation").width)
    assert "--set is deprecated" in capsys.readouterr().err
    assert main(["train", "segmentation", "--data", d, "--out", o, "--set", "bogus=1"]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == "diffav: error: unknown training setting(s): bogus"


def test_top_help_lists_every_command_with_its_summary(capsys, monkeypatch):
    """``diffav --help`` lists every command, those dispatched to modules of their own too, each
    with its one-line summary (wide columns: rich would wrap the lines otherwise)."""
    from diffav.cli.main import COMMANDS, MODULES, NESTED, SUMMARIES, _summary

    monkeypatch.setenv("COLUMNS", "400")
    assert set(SUMMARIES) == set(MODULES) | set(NESTED)  # a new command needs its line
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    usage = out.splitlines()[0]
    for name in [*COMMANDS, *MODULES, *NESTED]:
        summary = SUMMARIES.get(name) or _summary(COMMANDS[name][1].__doc__)
        assert name in usage and f"{name}" in out and summary in out, name


def test_no_sphinx_markup_in_any_commands_help(capsys, monkeypatch):
    """Every command's --help is plain text: the field docstrings it is built from carry no
    Sphinx roles (:mod:`...`, :func:`...`) and no ``literals`` (wide columns: no role wrapped
    across two lines)."""
    import re

    from diffav.cli.main import COMMANDS, MODULES, NESTED

    monkeypatch.setenv("COLUMNS", "400")
    commands = [[c] for c in COMMANDS] + [[c] for c in MODULES] + [[g, s] for g, sub in NESTED.items() for s in sub] + [[]]
    for argv in commands:
        assert main([*argv, "--help"]) == 0, argv
        out = capsys.readouterr().out
        assert out.strip(), argv
        markup = re.findall(r":[a-z]+:`[^`]*`|``[^`]*``", out)
        assert not markup, (argv, markup)


def test_completion_is_a_choice_and_its_spellings_still_parse(capsys, tmp_path):
    """``diffav avatar --help`` lists --completion's methods (from where they are declared), its
    help without Sphinx markup; a method outside them is refused when parsing (exit 2); mean-part and
    mean_part both still parse (the error is then about the missing photo, one line)."""
    from diffav.cli.avatar_cmd import COMPLETION_CHOICES
    from diffav.completion.methods import BASELINE_COMPLETIONS, LEARNT_COMPLETIONS

    assert set(COMPLETION_CHOICES) >= {*LEARNT_COMPLETIONS, "mean-part", "mean_part", "telea", "mirror", "prior"}
    assert main(["avatar", "--help"]) == 0
    out = capsys.readouterr().out
    assert "{" + ",".join(COMPLETION_CHOICES) + "}" in out
    block = out[out.index("--completion {"):]
    block = block[:block.index("--", len("--completion {"))]  # up to the next option
    assert "mean-part (each body part's" in " ".join(block.replace("│", " ").split()) and ":mod:" not in block
    assert main(["avatar", str(tmp_path / "p.png"), "--out", str(tmp_path / "o"), "--completion", "bogus"]) == 2
    assert "bogus" in capsys.readouterr().err
    for spelling in ("mean-part", "mean_part", BASELINE_COMPLETIONS[0]):
        rc, _, err = _run(capsys, ["avatar", str(tmp_path / "p.png"), "--out", str(tmp_path / "o"), "--completion", spelling])
        _assert_clean_error(rc, err, "p.png")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, needles", [
    (["render", "--rig", "nope"], ["invalid choice 'nope'", "--rig", "orbit", "diffav render --help"]),
    (["render", "--res", "abc"], ["--res", "'abc'"]),
    (["render", "--no-such-option"], ["--no-such-option"]),
    (["bogus"], ["bogus", "diffav --help"]),
    (["avatar", "p.png", "--completion", "magic"], ["magic", "mean-part", "prior", "diffav avatar --help"]),
    (["synth", "scans", "--n", "x"], ["--n", "'x'"]),
])
def test_an_option_tyro_cannot_parse_is_one_line(capsys, argv, needles):
    """tyro's boxed parse errors come out as one line, ``diffav: error: ...``, like every other
    bad input: the message, and where the help is."""
    rc, out, err = _run(capsys, argv)
    _assert_clean_error(rc, err, *needles)
    assert "╭" not in err and "│" not in err and not out
