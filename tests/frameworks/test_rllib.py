"""RLlib recipe (platoon_env.frameworks.rllib_ppo): render() and the end at T through
RLlib's ParallelPettingZooEnv, shared-policy PPO (new API stack) for a couple of
iterations on a local Ray with 2 env runners and on a two-node cluster on loopback.

These tests run in a CI step of their own (``bash .ci/ray.sh``: the ``.venv-ray``
virtual environment, because ray[rllib] pins gymnasium 1.2.2), so the module-level
``pytest.importorskip("ray")`` is what we want: the main suite, which has no ray,
skips this module cleanly, and the ray step runs all of it.

The two-node cluster runs in a network namespace of its own with only a loopback
interface (``ip netns``, needs root): Ray binds a node to the host's first
non-loopback address even when told 127.0.0.1, and inside the namespace 127.0.0.1 is
the only one. The test skips, saying why, where no namespace can be made.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray")
pytest.importorskip("ray.rllib")

from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv  # noqa: E402

from platoon_env import PlatoonParallelEnv, paper_example  # noqa: E402
from platoon_env.frameworks import rllib_ppo as rp  # noqa: E402
from tests.frameworks.conftest import stop_namespace_processes  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
# a short game (K = 10 steps) and small batches: a couple of iterations in seconds
SMALL = dict(overrides={"horizon": 2.0, "dt": 0.2}, u_max=10.0, iterations=2,
             num_env_runners=2, train_batch_size=200, minibatch_size=100, num_epochs=5,
             eval_seeds=(20000, 20001, 20002))


def test_render_through_rllib_wrapper() -> None:
    # the wrapper calls par_env.render(self.render_mode): one positional argument
    env = ParallelPettingZooEnv(PlatoonParallelEnv(paper_example(), render_mode="rgb_array"))
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    plain = ParallelPettingZooEnv(PlatoonParallelEnv(paper_example()))
    plain.reset(seed=0)
    assert plain.render() is None  # no render mode anywhere: nothing rendered
    plain.render_mode = "rgb_array"  # the wrapper's own mode is passed on
    np.testing.assert_array_equal(plain.render(), frame)
    # the training env of the recipe (standardised observations) renders too
    cfg = dict(rp.RLlibPPOConfig(**SMALL).env_config(), render_mode="rgb_array")
    train_env = rp.env_creator(cfg)
    train_env.reset(seed=0)
    assert train_env.render().dtype == np.uint8


def test_end_at_T_is_termination_through_wrapper() -> None:
    rc = rp.RLlibPPOConfig(**SMALL)
    env = rp.env_creator(rc.env_config())
    K = rc.game().n_steps
    obs, infos = env.reset(seed=1)
    assert set(obs) == {f"vehicle_{i}" for i in range(1, 5)}
    for k in range(K):
        assert env.observation_space["vehicle_1"].contains(obs["vehicle_1"])
        obs, rew, term, trunc, infos = env.step(
            {a: np.zeros(1, np.float32) for a in obs})
        assert term["__all__"] is (k == K - 1)
        assert trunc["__all__"] is False
    assert all(i["pi"] > 0 for i in infos.values())


def test_shared_policy_ppo_local_ray(local_ray: object) -> None:
    res = rp.train(rp.RLlibPPOConfig(**SMALL))
    assert [h["iteration"] for h in res.history] == [1, 2]
    assert res.env_steps >= 2 * SMALL["train_batch_size"]
    assert res.nodes == 1 and res.env_runner_nodes == 1
    assert res.resources["CPU"] == 2.0
    assert res.history[-1]["train_J_mean"] is not None  # info["pi"] at T, from the runners
    assert np.all(np.isfinite(res.pi_trained)) and np.all(np.isfinite(res.pi_untrained))
    assert list(res.policy.module.observation_space.shape) == [12]


def _netns_ok(name: str) -> bool:
    if shutil.which("ip") is None or os.geteuid() != 0:
        return False
    return subprocess.run(["ip", "netns", "add", name], capture_output=True).returncode == 0


def test_two_node_cluster_on_loopback(tmp_path: Path) -> None:
    import ray

    if ray.is_initialized():  # this process's local Ray is not part of the cluster
        ray.shutdown()
    ns = f"platoon-ray-{uuid.uuid4().hex[:8]}"
    if not _netns_ok(ns):
        pytest.skip("needs root and 'ip netns' (a namespace whose only address is "
                    "127.0.0.1) for a two-node Ray cluster on loopback")
    bindir = Path(sys.executable).parent
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "OPENBLAS_NUM_THREADS": "1",
           # worker nodes may join (conftest sets 0 for the single-node tests)
           "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "1"}

    def run(*cmd: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["ip", "netns", "exec", ns, *cmd], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=timeout)

    port = "6390"
    try:
        up = run("ip", "link", "set", "lo", "up")
        assert up.returncode == 0, up.stderr
        head = run(str(bindir / "ray"), "start", "--head", "--node-ip-address=127.0.0.1",
                   f"--port={port}", "--num-cpus=1", "--include-dashboard=false",
                   "--disable-usage-stats")
        assert head.returncode == 0, head.stdout + head.stderr
        worker = run(str(bindir / "ray"), "start", f"--address=127.0.0.1:{port}",
                     "--node-ip-address=127.0.0.1", "--num-cpus=1", "--disable-usage-stats")
        assert worker.returncode == 0, worker.stdout + worker.stderr
        out = tmp_path / "run"
        drv = run(sys.executable, "scripts/train_rllib.py", "--address", f"127.0.0.1:{port}",
                  "--iterations", "2", "--num-env-runners", "2", "--set", "horizon=2.0",
                  "--set", "dt=0.2", "--u-max", "10", "--train-batch-size", "200",
                  "--minibatch-size", "100", "--num-epochs", "5", "--eval-seeds", "3",
                  "--out", str(out), timeout=400)
        assert drv.returncode == 0, drv.stdout[-3000:] + drv.stderr[-3000:]
        result = json.loads((out / "result.json").read_text())
        assert result["nodes"] == 2 and result["resources"]["CPU"] == 2.0
        assert result["env_runner_nodes"] == 2  # one runner per node (1 CPU each)
        assert [h["iteration"] for h in result["history"]] == [1, 2]
        assert (out / "checkpoint").is_dir()
        nodes = run(sys.executable, "-c",
                    "import ray; ray.init(address='127.0.0.1:" + port + "', "
                    "log_to_driver=False); print(sorted({n['NodeManagerAddress'] "
                    "for n in ray.nodes()}))")
        assert nodes.stdout.strip().splitlines()[-1] == "['127.0.0.1']", nodes.stdout
    finally:
        stop_namespace_processes(ns)


def test_one_policy_for_all_agents_on_the_plain_env(local_ray: object) -> None:
    """RLlib's shared-policy mapping on the env as it is (no observation wrapper): every
    agent's space is the policy's, and one PPO iteration trains it."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    cfg = paper_example(horizon=2.0, dt=0.2, action_scale="normalized", u_max=3.0)
    name = "platoon_env_plain_shared"
    register_env(name, lambda _: ParallelPettingZooEnv(PlatoonParallelEnv(cfg)))
    probe = PlatoonParallelEnv(cfg)
    spaces = [probe.observation_space(a) for a in probe.possible_agents]
    assert all(s == spaces[0] for s in spaces)
    algo = (
        PPOConfig()
        .environment(name)
        .env_runners(num_env_runners=0)
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda aid, *a, **k: "shared")
        .training(train_batch_size_per_learner=40, minibatch_size=20, num_epochs=1)
        .learners(num_learners=0)
        .debugging(seed=0)
        .build_algo()
    )
    try:
        res = algo.train()
        assert res["training_iteration"] == 1
        module = algo.get_module("shared")
        assert module.observation_space == spaces[0]
        assert module.action_space == probe.action_space("vehicle_1")
    finally:
        algo.stop()
