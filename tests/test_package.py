"""Packaging and layout rules that keep the codebase honest (each of these has failed once on purpose)."""

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _readme_test_command() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"```(?:sh|bash)?\n(pip install -e \"\.\[test\]\"[^\n]*)\n```", text)
    assert m, "README.md must show the test set-up command in its own code block"
    return m.group(1)


def test_ci_runs_the_readme_test_command():
    cmd = _readme_test_command()
    assert cmd in (ROOT / ".ci" / "run").read_text()


def test_help_is_instant_and_does_not_import_warp():
    code = "import sys, warpfit.cli as c; c.build_parser(); print('warp' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_importing_warpfit_does_not_import_warp():
    code = "import sys, warpfit, warpfit.ops; print('warp' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_every_cli_command_module_exists():
    from warpfit import cli

    for name in cli.COMMANDS:
        assert (ROOT / "warpfit" / "commands" / f"{name}.py").exists(), name


def _is_kernel_decorator(dec) -> bool:
    node = dec.func if isinstance(dec, ast.Call) else dec
    return isinstance(node, ast.Attribute) and node.attr in ("kernel", "func", "struct", "func_native", "func_grad")


@pytest.mark.parametrize("path", sorted((ROOT / "kernels").glob("*.py")), ids=lambda p: p.name)
def test_kernels_modules_hold_device_code_only(path):
    """kernels/ holds @wp.kernel, @wp.func, @wp.struct only: no launches or host logic at import."""
    tree = ast.parse(path.read_text())
    for node in tree.body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):  # docstring
            continue
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Call):
            f = node.value.func
            assert isinstance(f, ast.Attribute) and f.attr == "set_module_options", (
                f"{path.name}:{node.lineno}: only wp.set_module_options(...) may be called at module level"
            )
            continue
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            assert node.decorator_list and all(_is_kernel_decorator(d) for d in node.decorator_list), (
                f"{path.name}:{node.lineno}: '{node.name}' must be a @wp.kernel, @wp.func or @wp.struct"
            )
            continue
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            # module constants (wp.constant(...) or literals) and device types (wp.types.vector/matrix(...))
            value = node.value
            ok = isinstance(value, ast.Constant) or (
                isinstance(value, ast.Call) and isinstance(value.func, ast.Attribute)
                and value.func.attr in ("constant", "vector", "matrix")
            )
            assert ok, f"{path.name}:{node.lineno}: module-level assignments must be constants or device types"
            continue
        pytest.fail(f"{path.name}:{node.lineno}: unexpected top-level statement {type(node).__name__}")


def test_only_ops_launches_kernels():
    """Pipeline code calls the launchers in warpfit/ops, never wp.launch directly."""
    offenders = []
    for path in (ROOT / "warpfit").rglob("*.py"):
        if "ops" in path.relative_to(ROOT / "warpfit").parts:
            continue
        if re.search(r"\bwp\.launch\(|\bwarp\.launch\(", path.read_text()):
            offenders.append(str(path.relative_to(ROOT)))
    assert not offenders, offenders


def test_no_assert_on_user_input_in_package():
    """`assert` disappears under python -O: the package must not use it."""
    offenders = []
    for base in ("warpfit", "kernels"):
        for path in (ROOT / base).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Assert):
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders, offenders


def test_pyproject_lists_every_package():
    tomllib = pytest.importorskip("tomllib")

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(cfg["tool"]["setuptools"]["packages"])
    found = {"warpfit.kernels"}
    for init in (ROOT / "warpfit").rglob("__init__.py"):
        found.add(".".join(init.parent.relative_to(ROOT).parts))
    assert found == listed, f"listed {sorted(listed)} vs found {sorted(found)}"
    assert cfg["tool"]["setuptools"]["package-dir"]["warpfit.kernels"] == "kernels"


def test_warpfit_error_is_the_root_of_every_error():
    import warpfit.errors as e

    for name in dir(e):
        obj = getattr(e, name)
        if isinstance(obj, type) and issubclass(obj, Exception) and obj.__module__ == e.__name__:
            assert issubclass(obj, e.WarpfitError), name


def test_warp_init_drops_only_the_no_driver_notice(capfd):
    """What Warp's native library prints at init goes to stderr (fd 2), except its "no CUDA driver" line."""
    import os

    from warpfit import runtime

    class FakeWarp:
        def init(self):
            os.write(2, b"Warp CUDA warning: Could not find or load the NVIDIA CUDA driver. GPU execution will not "
                        b"be available.\nWarp error: something else\n")

    runtime._init_without_driver_notice(FakeWarp())
    err = capfd.readouterr().err
    assert "something else" in err and "NVIDIA CUDA driver" not in err

    class FailingWarp:
        def init(self):
            os.write(2, b"Warp error: why it failed\n")
            raise RuntimeError("init failed")

    with pytest.raises(RuntimeError, match="init failed"):
        runtime._init_without_driver_notice(FailingWarp())
    assert "why it failed" in capfd.readouterr().err  # passed on before the exception


def test_a_bad_input_run_prints_one_line_after_warp_starts(tmp_path):
    """The whole process's stderr (native writes included) is one line: Warp is initialised (the device is
    resolved) before the shape file is read and refused."""
    from warpfit.synth import make_capture

    cap = make_capture(seed=3, cameras=4, size=64, pose="apose", device="cpu").write(tmp_path / "cap")
    bad = tmp_path / "shape.json"
    bad.write_text('{"shape": [0.5]}')
    out = subprocess.run([sys.executable, "-m", "warpfit", "fit", str(cap), "--out", str(tmp_path / "o"),
                          "--device", "cpu", "--shape-from", str(bad), "--no-progress"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warpfit: error:") and "1 coefficients" in lines[0], out.stderr
    assert not (tmp_path / "o").exists()
