"""Transfer to the Robotarium: the numpy forward pass equals the torch policy, the game's
observation and VMAS's point-mass step are reproduced, the arena map round-trips, the exported
submission runs headless without torch, and the evaluation writes its results."""

import copy
import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.environments import task_config_registry
from benchmarl.experiment import Experiment
from benchmarl.models import MlpConfig
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.policy_io import export_group_policies
from benchmarl_gaingain.transfer import robotarium
from benchmarl_gaingain.transfer.numpy_policy import (
    ACTIVATIONS,
    ArenaMap,
    GameLoop,
    NumpyPolicy,
    observations,
    TeamDynamics,
    TrapMonitor,
    TrapRule,
)
from test_outputs_cli import strict_json
from test_plugin import tiny_experiment_config

TASK = "gaingain/simple_tag_3v3"


def experiment_for(tmp_path, share_params=True, comm_radius=None, model=None, task_options=None) -> Experiment:
    """An untrained tiny MAPPO experiment on the 3v3 game: ours (or ``model``), an MLP critic."""
    task = task_config_registry[TASK].get_from_yaml()
    task.config.update(max_steps=5, **(task_options or {}))
    if model is None:
        model = AttentionGainConfig.get_from_yaml()
        model.comm_radius = comm_radius
    config = tiny_experiment_config(tmp_path)
    config.share_policy_params = share_params
    return Experiment(
        task=task,
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=model,
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=config,
    )


def random_observations(rng, batch, n_agents, n_obstacles=2, n_others=5):
    """The 33-dim format: own velocity and position, obstacle offsets, then per other agent
    offset, velocity and a 0/1 visibility flag (the whole block zero when the flag is 0)."""
    shape = (batch, n_agents, 2)
    own = np.concatenate([rng.uniform(-1.3, 1.3, shape), rng.uniform(-1, 1, shape)], -1)
    obstacles = rng.uniform(-2, 2, (batch, n_agents, 2 * n_obstacles))
    flags = rng.integers(0, 2, (batch, n_agents, n_others, 1)).astype(float)
    others = (batch, n_agents, n_others, 2)
    blocks = np.concatenate([rng.uniform(-1, 1, others), rng.uniform(-1.3, 1.3, others), flags], -1) * flags
    return np.concatenate([own, obstacles, blocks.reshape(batch, n_agents, -1)], -1)


@pytest.mark.parametrize(
    "share_params, comm_radius, gain_layer_width",
    [(True, None, None), (False, 0.6, None), (True, 0.6, 16)],
    ids=["shared-all-neighbours", "per-agent-radius", "wide-last-layer"],
)
def test_numpy_forward_pass_matches_torch_policy(tmp_path, share_params, comm_radius, gain_layer_width):
    model = AttentionGainConfig.get_from_yaml()
    model.comm_radius, model.gain_layer_width = comm_radius, gain_layer_width
    experiment = experiment_for(tmp_path, share_params, model=model)
    generator = torch.Generator().manual_seed(1)
    rng = np.random.default_rng(0)
    for group, policy in experiment.group_policies.items():
        with torch.no_grad():  # trained-looking weights: larger than the initialisation
            for parameter in policy.parameters():
                parameter.add_(0.5 * torch.randn(parameter.shape, generator=generator))
        obs = random_observations(rng, 256, 3)
        assert obs.shape[-1] == 33
        td = TensorDict({(group, "observation"): torch.tensor(obs, dtype=torch.float32)}, batch_size=[256])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            policy(td)
        ours = NumpyPolicy(robotarium.policy_arrays(policy, group))
        obs32 = obs.astype(np.float32)  # what the torch policy saw
        # The mean unbounded by tanh reaches |loc| ~ 8 here, where float32 rounding alone is
        # ~1e-5: compare it with the same policy run in float64, the numpy pass's precision.
        td64 = TensorDict({(group, "observation"): torch.tensor(obs32, dtype=torch.float64)}, batch_size=[256])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            copy.deepcopy(policy).double()(td64)
        assert np.abs(ours.loc(obs32) - td64[group, "loc"].numpy()).max() <= 1e-5
        assert np.abs(ours(obs32) - td[group, "action"].numpy()).max() <= 1e-5
        assert np.abs(td[group, "action"].numpy()).max() > 0.5  # not a trivially small action


@pytest.mark.parametrize("name", sorted(ACTIVATIONS))
def test_numpy_activations_match_torch(name):
    x = torch.linspace(-6, 6, 101, dtype=torch.float64)
    assert np.allclose(ACTIVATIONS[name](x.numpy()), getattr(torch.nn, name)()(x).numpy(), atol=1e-12)


@pytest.fixture
def vmas_env():
    task = task_config_registry[TASK].get_from_yaml()
    env = task.get_env_fun(num_envs=1, continuous_actions=True, seed=0, device="cpu")()
    env.reset()
    yield env._env
    env.close()


def test_observations_match_the_scenario(vmas_env):
    rng = np.random.default_rng(3)
    world = vmas_env.world
    positions, velocities = rng.uniform(-1, 1, (6, 2)), rng.uniform(-1, 1, (6, 2))
    obstacles = rng.uniform(-0.9, 0.9, (2, 2))
    for agent, p, v in zip(world.agents, positions, velocities):
        agent.set_pos(torch.tensor(p[None], dtype=torch.float32), batch_index=None)
        agent.set_vel(torch.tensor(v[None], dtype=torch.float32), batch_index=None)
    for obstacle, p in zip(world.landmarks, obstacles):
        obstacle.set_pos(torch.tensor(p[None], dtype=torch.float32), batch_index=None)
    expected = torch.cat([vmas_env.scenario.observation(agent) for agent in world.agents]).numpy()
    state = lambda x: x.astype(np.float32).astype(np.float64)  # noqa: E731  (VMAS holds float32)
    ours = observations(state(positions), state(velocities), state(obstacles), 3, 1.0)
    assert ours.shape == (6, 33)
    assert np.abs(ours - expected).max() < 1e-6
    assert 0 < ours[:, 12::5].sum() < 30  # some agents hidden, some seen


def test_team_dynamics_reproduce_a_vmas_step(vmas_env):
    world = vmas_env.world
    grid = np.array([[-0.6, -0.4], [0.0, -0.4], [0.6, -0.4], [-0.6, 0.4], [0.0, 0.4], [0.6, 0.4]])
    start = np.random.default_rng(4).uniform(-0.5, 0.5, (6, 2))
    start[0] = [0.8, 0.8]  # with action [1, 1], faster than max_speed: the clamp acts
    actions = np.array([[1.0, 1.0], [-0.3, 0.2], [0.0, -1.0], [1.0, -1.0], [0.5, 0.1], [-0.2, 0.9]])
    for agent, p, v in zip(world.agents, grid, start):
        agent.set_pos(torch.tensor(p[None], dtype=torch.float32), batch_index=None)
        agent.set_vel(torch.tensor(v[None], dtype=torch.float32), batch_index=None)
    for obstacle, p in zip(world.landmarks, ([0.9, 0.9], [-0.9, 0.9])):
        obstacle.set_pos(torch.tensor([p], dtype=torch.float32), batch_index=None)
    vmas_env.step([torch.tensor(a[None], dtype=torch.float32) for a in actions])
    moved = np.stack([agent.state.vel[0].numpy() for agent in world.agents])
    for rows, agent in ((slice(0, 3), world.agents[0]), (slice(3, 6), world.agents[3])):
        dynamics = TeamDynamics(
            agent.u_multiplier, agent.max_speed, agent.mass, world._drag, world.dt, world._substeps
        )
        assert np.abs(dynamics.next_velocity(start[rows], actions[rows]) - moved[rows]).max() < 1e-5
    assert np.isclose(np.linalg.norm(moved[0]), world.agents[0].max_speed, atol=1e-5)


@pytest.mark.parametrize("safety_radius, scale", [(0.17, 0.915), (0.13, 0.935)])
def test_arena_map_is_isotropic_round_trips_and_fits_the_certificate(safety_radius, scale):
    arena, steps, square = robotarium.arena_map(
        [-1.6, 1.6, -1.0, 1.0], safety_radius, bound=1.0, fastest=1.3, dt=0.1, time_step=0.033
    )
    assert isinstance(arena, ArenaMap) and np.isclose(arena.scale, scale) and steps == 19
    assert square == [-1.0, 1.0, -1.0, 1.0]  # the largest centred square: 2 x 2 m
    # The certificate keeps points safety_radius / 2 inside the square: the training arena's image.
    assert np.isclose(arena.half_extent(), 1.0 - safety_radius / 2)
    assert np.isclose(arena.time_dilation, 19 * 0.033 / 0.1)
    rng = np.random.default_rng(5)
    p, v = rng.uniform(-1, 1, (50, 2)), rng.uniform(-1.3, 1.3, (50, 2))
    assert np.allclose(arena.to_training(arena.to_physical(p)), p)
    assert np.allclose(arena.velocity_to_training(arena.velocity_to_physical(v)), v)
    # One scale: a distance maps to the same length in every direction.
    directions = np.stack([np.cos(np.linspace(0, np.pi, 7)), np.sin(np.linspace(0, np.pi, 7))], -1)
    assert np.allclose(np.linalg.norm(arena.to_physical(0.125 * directions), axis=-1), 0.125 * scale)
    fastest = arena.velocity_to_physical(np.array([1.3, 0.0]))
    assert 0.18 < np.linalg.norm(fastest) <= robotarium.MAGNITUDE_LIMIT


@pytest.mark.parametrize("radius", [0.1, 1.2])
def test_a_safety_radius_rps_refuses_is_named(radius, tmp_path, capsys):
    with pytest.raises(ValueError, match=f"safety radius {radius} m"):
        robotarium.arena_map([-1.6, 1.6, -1.0, 1.0], radius, 1.0, 1.3, 0.1, 0.033)
    with pytest.raises(SystemExit):
        robotarium.main(["--policies", str(tmp_path), "--safety-radius", str(radius), "--out", str(tmp_path / "out")])
    assert f"safety radius {radius} m" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


RULE = TrapRule(distance=0.22, speed_fraction=0.25, hold_time=1.0)


def trap_run(steps, period=0.6, n_pursuers=1):
    """Feeds (pursuer offset from the evader, evader displacement per step, evader command)
    steps to a monitor with one pursuer and one evader; returns it."""
    monitor = TrapMonitor(RULE, n_pursuers, 1, period)
    evader = np.zeros(2)
    for offset, moved, command in steps:
        start = np.array([evader + offset, evader])
        evader = evader + moved
        monitor.update(start, np.array([evader + offset, evader]), np.array([[0.0, 0.0], command]))
    return monitor


def test_trap_needs_a_close_pursuer_and_a_blocked_evader_for_the_hold_time():
    close, far = np.array([0.2, 0.0]), np.array([0.3, 0.0])
    push, pinned = np.array([0.1, 0.0]), np.zeros(2)
    # 1 s at 0.6 s per step: 2 steps; trapped at the end of the second.
    monitor = trap_run([(close, pinned, push)] * 2)
    assert monitor.hold_steps == 2 and monitor.trapped_at[0] == pytest.approx(1.2) and monitor.game_over()
    assert np.isnan(trap_run([(close, pinned, push)]).trapped_at[0])  # 0.6 s is not 1 s
    assert np.isnan(trap_run([(far, pinned, push)] * 5).trapped_at[0])  # nobody close
    # moving at 0.03 m/s of 0.1 commanded (0.3 > 0.25): it gets away, slowly
    assert np.isnan(trap_run([(close, np.array([0.018, 0.0]), push)] * 5).trapped_at[0])
    # moving at 0.02 m/s of 0.1 (0.2 < 0.25): held
    assert trap_run([(close, np.array([0.012, 0.0]), push)] * 2).trapped_at[0] == pytest.approx(1.2)
    # standing still by choice is not being trapped
    assert np.isnan(trap_run([(close, pinned, np.zeros(2))] * 5).trapped_at[0])
    # a free step breaks the streak; the trap counts once, at its first time
    broken = trap_run([(close, pinned, push), (far, pinned, push), (close, pinned, push), (close, pinned, push)])
    assert broken.trapped_at[0] == pytest.approx(2.4)
    again = trap_run([(close, pinned, push)] * 2 + [(far, push, push)] * 2 + [(close, pinned, push)] * 2)
    assert again.trapped_at[0] == pytest.approx(1.2)
    assert TrapMonitor(RULE, 1, 1, 0.5).hold_steps == 2  # an exact multiple does not round up


class StubRobots:
    """rps's Robotarium interface, robots pinned where they start (every command blocked)."""

    number_of_robots, wheel_radius, base_length, max_wheel_velocity = 4, 0.016, 0.105, 12.5

    def __init__(self, poses):
        self.poses, self.steps = poses, 0

    def get_poses(self):
        return self.poses

    def set_velocities(self, ids, dxu):
        pass

    def step(self):
        self.steps += 1


def test_the_game_loop_ends_when_every_evader_is_trapped():
    # two pursuers each beside an evader; every evader pushes, and the certificate blocks all
    poses = np.array([[0.0, 0.5, 0.2, 0.7], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    controller = SimpleNamespace(command=lambda points: np.tile([0.1, 0.0], (4, 1)))
    monitor = TrapMonitor(RULE, 2, 2, step_period=5 * 0.033)
    loop = GameLoop(
        StubRobots(poses), controller, lambda dxi, pose: dxi, lambda pose: pose[:2],
        lambda dxi, x: np.zeros_like(dxi), steps_per_action=5, monitor=monitor,
    )
    trace = loop.run(iterations=1000)
    hold = monitor.hold_steps  # ceil(1 s / 0.165 s) = 7 steps
    assert hold == 7 and len(trace.command_change) == hold * 5 and loop.robotarium.steps == hold * 5
    assert trace.poses.shape[0] == hold * 5 + 1 and np.allclose(trace.trapped_at, hold * 5 * 0.033)
    # one evader out of reach: the game runs all its iterations
    poses[0, 3] = 0.9
    trace = GameLoop(
        StubRobots(poses), controller, lambda dxi, pose: dxi, lambda pose: pose[:2],
        lambda dxi, x: np.zeros_like(dxi), 5, TrapMonitor(RULE, 2, 2, 5 * 0.033),
    ).run(iterations=100)
    assert len(trace.command_change) == 100 and trace.poses.shape[0] == 101
    assert np.isclose(trace.trapped_at[0], hold * 5 * 0.033) and np.isnan(trace.trapped_at[1])


def test_vmas_traps_apply_the_same_rule_to_a_rollout():
    """One pursuer and one evader: the evader pinned (its action pushes, its position stays)
    beside the pursuer from step 1 on, on the Robotarium's clock of a real game config."""
    game = {
        "n_pursuers": 1,
        "arena": {"scale": 0.915, "time_dilation": 6.27, "training_bound": 1.0},
        "steps_per_action": 19,
        "time_step": 0.033,
        "trap": {"distance": 0.22, "speed_fraction": 0.25, "hold_time": 1.0},
        "dynamics": {
            team: {"u_multiplier": 3.0, "max_speed": 1.0, "mass": 1.0, "drag": 0.25, "dt": 0.1, "substeps": 10}
            for team in ("pursuer", "evader")
        },
    }
    steps = 6
    observation = torch.zeros(1, steps, 1, 33)
    pursuer = observation.clone()
    pursuer[..., 2:4] = torch.tensor([0.2, 0.0])  # 0.183 m from the evader on the robots
    evader = observation.clone()
    evader[0, 0, 0, 2:4] = torch.tensor([-0.3, 0.0])  # step 0: it arrives at the origin
    evader_next = observation.clone()
    action = torch.zeros(1, steps, 1, 2)
    action[..., 0] = 1.0
    played = TensorDict(
        {
            ("pursuer", "observation"): pursuer,
            ("pursuer", "action"): torch.zeros(1, steps, 1, 2),
            ("evader", "observation"): evader,
            ("evader", "action"): action,
            ("next", "pursuer", "observation"): pursuer.clone(),
            ("next", "evader", "observation"): evader_next,
        },
        batch_size=[1, steps],
    )
    times = robotarium.vmas_trap_times(played, game)
    period = 19 * 0.033  # 0.627 s: 2 steps make 1 s
    assert times.shape == (1, 1) and times[0, 0] == pytest.approx(3 * period)


def test_separate_spreads_overlapping_starts():
    # coincident points, and a pair whose push the box clips
    points = np.array([[0.0, 0.0], [0.05, 0.0], [0.05, 0.0], [1.5, 0.9], [-1.42, -0.77], [-1.36, -0.79]])
    half = np.array([1.515, 0.915])
    spread = robotarium.separate(points, 0.29, half)
    distances = np.linalg.norm(spread[:, None] - spread[None], axis=-1)[np.triu_indices(len(points), 1)]
    assert distances.min() >= 0.29 - 1e-9 and (np.abs(spread) <= half).all()
    assert np.allclose(spread[3], points[3])


@pytest.fixture(scope="module")
def policy_folder(tmp_path_factory):
    experiment = experiment_for(tmp_path_factory.mktemp("run"))
    return export_group_policies(experiment, tmp_path_factory.mktemp("policies"))["pursuer"].parent


def test_episodes_start_where_play_starts(policy_folder):
    pytest.importorskip("rps")
    loaded = robotarium.load_team_policies(policy_folder)
    _, starts = robotarium.game_config(loaded, 3, seed=2, steps=5, safety_radius=0.17)
    task = task_config_registry[TASK].get_task(loaded["pursuer"].task_config)
    env = task.get_env_fun(num_envs=3, continuous_actions=True, seed=2, device="cpu")()
    rollout = env.rollout(max_steps=1, break_when_any_done=False)  # index 0 holds the reset state
    first = torch.cat([rollout[team, "observation"][:, 0, :, 2:4] for team in ("pursuer", "evader")], dim=1)
    assert np.array_equal(np.stack([points for _, points in starts]), first.numpy())


# Imports the submission must not make: it runs on the Robotarium with numpy and rps only.
NO_TORCH = """
import runpy, sys
class Forbidden:
    def find_spec(self, name, path=None, target=None):
        top = name.split(".")[0]
        if top in {"torch", "benchmarl", "benchmarl_gaingain", "torchrl", "tensordict", "vmas"}:
            raise ImportError("the submission imported " + name)
sys.meta_path.insert(0, Forbidden())
runpy.run_path("main.py", run_name="__main__")
print("torch" in sys.modules)
"""


def test_exported_submission_runs_headless_without_torch(policy_folder, tmp_path):
    pytest.importorskip("rps")
    folder = robotarium.export_submission(policy_folder, tmp_path / "submission")
    files = sorted(p.name for p in folder.iterdir())
    assert files == ["evader.npz", "game.json", "main.py", "numpy_policy.py", "pursuer.npz"]
    game = strict_json((folder / "game.json").read_text())
    assert np.array(game["initial_conditions"]).shape == (3, 6) and game["iterations"] == 5 * 19
    assert game["trap"] == {"distance": 0.17 + 0.05, "speed_fraction": 0.25, "hold_time": 1.0}
    done = subprocess.run(
        [sys.executable, "-c", NO_TORCH, "--headless", "--iterations", "35"],
        cwd=folder,
        env={**os.environ, "MPLBACKEND": "Agg"},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert "DEBUG OUTPUT" in done.stdout and done.stdout.strip().endswith("False")
    assert "evader 2: " in done.stdout and "game over after 35 iterations" in done.stdout


def test_run_writes_csv_json_and_figures(policy_folder, tmp_path):
    pytest.importorskip("rps")
    table = robotarium.run(policy_folder, episodes=2, seed=0, steps=3, out=tmp_path, safety_radius=0.13)
    assert len(table) == 2 and (table["iterations"] <= 3 * 19).all()
    saved = pd.read_csv(tmp_path / "episodes.csv")
    for simulator in ("vmas", "robotarium"):
        for column in ("trapped", "game_end_s", "trap_s_evader0", "trap_s_evader2"):
            assert f"{simulator}_{column}" in saved
    for column in ("vmas_catches", "robotarium_catches", "min_distance_m", "min_pursuer_evader_m", "barrier_interventions"):
        assert column in saved
    assert (saved["min_distance_m"] > 0).all()
    summary = strict_json((tmp_path / "summary.json").read_text())
    assert summary["seed"] == 0 and summary["episodes"] == 2 and summary["versions"]["benchmarl"]
    assert summary["game"]["barrier"]["safety_radius"] == 0.13 and summary["traps"]["vmas"]["evaders"] == 6
    assert summary["game"]["physical_radii_m"]["catch"] == pytest.approx(0.125 * 0.935)
    assert "benchmarl_gaingain.transfer.robotarium" in summary["command"]
    for name in ("snapshots.png", "episode0.gif"):
        assert (tmp_path / name).stat().st_size > 0


def test_torch_team_policy_plays_the_policys_deterministic_action(tmp_path):
    experiment = experiment_for(tmp_path, model=MlpConfig.get_from_yaml())
    folder = export_group_policies(experiment, tmp_path / "policies")["pursuer"].parent
    loaded = robotarium.load_team_policies(folder)
    team = robotarium.team_policy(loaded["pursuer"])
    assert isinstance(team, robotarium.TorchTeamPolicy)
    obs = random_observations(np.random.default_rng(6), 1, 3)[0]
    td = TensorDict({("pursuer", "observation"): torch.tensor(obs[None], dtype=torch.float32)}, batch_size=[1])
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        loaded["pursuer"].policy(td)
    assert np.array_equal(team(obs), td["pursuer", "action"][0].double().numpy())
    assert team(obs).shape == (3, 2)


def test_the_command_writes_one_folder_per_setting_and_a_table(policy_folder, tmp_path, monkeypatch):
    pytest.importorskip("rps")
    monkeypatch.setattr(robotarium, "QUICK_STEPS", 2)
    out = tmp_path / "out"
    arguments = ["--policies", str(policy_folder), "--safety-radius", "0.17", "0.13", "--quick", "--episodes", "1", "--out", str(out)]
    robotarium.main(arguments)
    transfer = pd.read_csv(out / "transfer.csv")
    assert list(transfer["safety_radius_m"]) == [0.17, 0.13] and (transfer["episodes"] == 1).all()
    for radius in ("0.17", "0.13"):
        assert (out / robotarium.setting_folder(policy_folder, float(radius)) / "episodes.csv").exists()
    with pytest.raises(SystemExit):  # an earlier run's files stay unless --overwrite
        robotarium.main(arguments)
    robotarium.main([*arguments, "--overwrite"])


def test_two_settings_that_would_share_a_folder_are_refused(tmp_path, capsys):
    twins = [tmp_path / "a" / "mappo" / "mlp", tmp_path / "b" / "mappo" / "mlp"]
    for arguments in (
        ["--policies", str(twins[0]), "--safety-radius", "0.17", "0.17"],
        ["--policies", *map(str, twins)],
    ):
        with pytest.raises(SystemExit):
            robotarium.main([*arguments, "--out", str(tmp_path / "out")])
        assert "two settings would write the same folder mappo_mlp/safety_0.17" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_without_the_simulator_the_command_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    for module in ("rps", "rps.robotarium", "cvxopt"):
        monkeypatch.setitem(sys.modules, module, None)  # their import fails with ModuleNotFoundError
    for command in (["--out", str(tmp_path / "out")], ["--export", str(tmp_path / "submission")]):
        with pytest.raises(SystemExit):
            robotarium.main(["--policies", str(tmp_path / "policies"), *command])
        error = capsys.readouterr().err
        assert "the Robotarium simulator is not installed" in error
        assert 'pip install -e ".[robotarium]" (or: pip install robotarium-python-simulator cvxopt)' in error
    assert sorted(tmp_path.iterdir()) == []  # refused before writing anything
