"""The package as a wheel: what `pip install .` (not editable) ships, used from another folder,
and what `import benchmarl_gaingain` makes visible to BenchMARL."""

import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# Run from a folder outside the repository, importing only the unpacked wheel: every config and
# task must come from inside the installed package, and BenchMARL must see our names.
USE_INSTALLED_WHEEL = textwrap.dedent(
    """
    import sys
    from pathlib import Path

    wheel_root = Path(sys.argv[1])
    import benchmarl_gaingain
    import hydra_plugins.benchmarl_gaingain as plugin
    for module in (benchmarl_gaingain, plugin):
        assert wheel_root in Path(module.__file__).parents, module.__file__

    from benchmarl.environments import task_config_registry
    from benchmarl.models import model_config_registry
    from benchmarl_gaingain.models import AttentionGainConfig
    from benchmarl_gaingain.plugin import TASKS
    assert model_config_registry["attention_gain"] is AttentionGainConfig
    for name, task in TASKS.items():
        assert task_config_registry[name] is task
        task.get_task()  # its yaml, from inside the wheel

    from hydra import compose, initialize_config_module
    with initialize_config_module(config_module="benchmarl.conf", version_base=None):
        cfg = compose("config", overrides=["model=attention_gain", "task=gaingain/simple_tag_3v3"])
    assert list(cfg.experiment.loggers) == ["csv"] and "clip_epsilon" in cfg.algorithm  # MAPPO
    assert cfg.task.num_pursuers == 3 and cfg.model.name == "attention_gain"
    print("ok")
    """
)


@pytest.fixture(scope="module")
def wheel_root(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    # build from a copy of the sources: setuptools leaves a build/ folder where it builds
    source = out / "source"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", ".ci-venv", "build", "*.egg-info", "results", "policies", "__pycache__"))
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(source), "--no-deps", "--quiet", "-w", str(out)],
        check=True, capture_output=True, text=True,
    )
    (wheel,) = out.glob("benchmarl_gaingain-*.whl")
    root = out / "unpacked"
    with zipfile.ZipFile(wheel) as archive:
        archive.extractall(root)
    return root


def test_wheel_ships_every_config_and_task(wheel_root):
    package = wheel_root / "benchmarl_gaingain"
    for source, shipped in (("conf", package / "conf"), ("tasks", package / "tasks")):
        pattern = "*.yaml" if source == "conf" else "*.py"
        expected = {p.relative_to(REPO / source) for p in (REPO / source).rglob(pattern)}
        assert expected and expected <= {p.relative_to(shipped) for p in shipped.rglob(pattern)}


def test_installed_wheel_works_from_another_folder(wheel_root, tmp_path):
    result = subprocess.run(
        [sys.executable, "-c", USE_INSTALLED_WHEEL, str(wheel_root)],
        cwd=tmp_path, capture_output=True, text=True, env={"PYTHONPATH": str(wheel_root), "PATH": "/usr/bin:/bin"},
    )
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr[-3000:]


def test_import_registers_models_and_tasks():
    result = subprocess.run(
        [sys.executable, "-c",
         "import benchmarl_gaingain; from benchmarl.models import model_config_registry as m; "
         "from benchmarl.environments import task_config_registry as t; "
         "benchmarl_gaingain.register(); "  # idempotent
         "print(m['attention_gain'].__name__, m['radius_gnn'].__name__, 'gaingain/simple_tag_3v3' in t)"],
        cwd=REPO.parent, capture_output=True, text=True,
    )
    assert result.stdout.split() == ["AttentionGainConfig", "RadiusGnnConfig", "True"], result.stderr[-3000:]


def test_the_installed_package_composes_from_another_folder(tmp_path):
    """As installed for these tests (editable in CI), hydra finds our plugin from any folder."""
    script = (
        "from hydra import compose, initialize_config_module\n"
        "with initialize_config_module(config_module='benchmarl.conf', version_base=None):\n"
        "    cfg = compose('config', overrides=['model=attention_gain', 'task=vmas/simple_tag'])\n"
        "print(cfg.model.name, list(cfg.experiment.loggers))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True)
    assert result.stdout.split() == ["attention_gain", "['csv']"], result.stderr[-3000:]
