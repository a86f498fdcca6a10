"""Trains the tag game's defenders with RLlib's PPO (one policy shared by every defender).

Local (a Ray instance started in-process, the default)::

    pip install ./server/py -r server/py/requirements-torch.txt -r server/py/requirements-rllib.txt
    python server/py/examples/rllib_defenders.py --teams 2v2 --iterations 50

On a Ray cluster, unchanged: install the same packages on every node (the wheel holds the native
game), start the cluster (``ray start --head`` on one node, ``ray start --address HEAD:6379`` on
the others), then on any node run it with the cluster's address and as many env runners as there
are spare CPUs::

    RAY_ADDRESS=auto python server/py/examples/rllib_defenders.py --env-runners 16

``ray.init()`` joins the cluster ``RAY_ADDRESS`` names and starts a local instance otherwise; or
submit it as a Ray job (``ray job submit --address http://HEAD:8265 -- python ...``).

Each iteration prints the mean episode return per defender and the defenders' win rate (the
attackers failing to reach the fort); ``--json`` prints the last iteration as JSON (the smoke test
reads it). The defenders' infos are cut to the outcome before RLlib stores them (the concepts and
the schema stay out of its episodes).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import ray
from pettingzoo.utils.wrappers import BaseParallelWrapper
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env

import intervene

ENV_NAME = "intervene_tag"


class OutcomeInfos(BaseParallelWrapper):
    """Keeps only the outcome in ``infos`` (RLlib stores every info of every step)."""

    def reset(self, seed=None, options=None):
        obs, _ = self.env.reset(seed=seed, options=options)
        return obs, {a: {} for a in obs}

    def step(self, actions):
        obs, rew, term, trunc, infos = self.env.step(actions)
        return obs, rew, term, trunc, {a: {"outcome": i["outcome"]} for a, i in infos.items()}


def make_env(config: dict):
    return ParallelPettingZooEnv(OutcomeInfos(intervene.parallel_env(**config)))


class WinRate(RLlibCallback):
    """Logs ``defenders_win``: 1 when an episode ended other than by the fort being reached."""

    def on_episode_end(self, *, episode, metrics_logger=None, **kwargs):
        infos = episode.get_infos(-1)
        outcome = next((i.get("outcome") for i in infos.values() if i), None)
        if metrics_logger is not None and outcome is not None:
            metrics_logger.log_value("defenders_win", float(outcome != "fort_reached"), reduce="mean", window=100)


def build_config(a) -> PPOConfig:
    env_config = {"teams": a.teams, "profile": a.profile, "observation_frame": a.frame, "seed": a.seed}
    probe = intervene.parallel_env(**env_config)
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config)
        .env_runners(num_env_runners=a.env_runners, rollout_fragment_length="auto")
        .multi_agent(
            policies={"defender"},
            policy_mapping_fn=lambda agent_id, *args, **kwargs: "defender",
        )
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(
                rl_module_specs={
                    "defender": RLModuleSpec(
                        observation_space=probe.observation_space(probe.possible_agents[0]),
                        action_space=probe.action_space(probe.possible_agents[0]),
                        model_config={"fcnet_hiddens": [128, 128]},
                    )
                }
            )
        )
        .training(
            train_batch_size_per_learner=a.batch,
            minibatch_size=min(a.batch, 512),
            num_epochs=a.epochs,
            lr=a.lr,
            gamma=0.99,
        )
        .callbacks(WinRate)
        .debugging(seed=a.seed)
    )


def main():
    ap = argparse.ArgumentParser(description="Train the tag game's defenders with RLlib PPO")
    ap.add_argument("--teams", default="2v2")
    ap.add_argument("--profile", default="sim")
    ap.add_argument("--frame", default="egocentric")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--env-runners", type=int, default=1, help="sampling actors (0: sample in the driver)")
    ap.add_argument("--batch", type=int, default=4000, help="env steps per training batch")
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--num-cpus", type=int, default=None, help="CPUs of a local Ray instance")
    ap.add_argument("--json", action="store_true", help="print the last iteration's figures as JSON")
    a = ap.parse_args()

    register_env(ENV_NAME, make_env)
    # RAY_ADDRESS (a cluster) when set, else a local instance.
    ray.init(num_cpus=None if os.environ.get("RAY_ADDRESS") else a.num_cpus, include_dashboard=False)
    algo = build_config(a).build_algo()
    last = {}
    start = time.time()
    for it in range(1, a.iterations + 1):
        r = algo.train()
        runners = r.get("env_runners", {})
        last = {
            "iteration": it,
            "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)),
            "episodes": int(runners.get("num_episodes_lifetime", 0)),
            "episode_return_mean": runners.get("episode_return_mean"),
            "defenders_win": runners.get("defenders_win"),
            "seconds": round(time.time() - start, 1),
        }
        if not a.json:
            print(
                f"iter {it:3d}  steps {last['env_steps']:8d}  episodes {last['episodes']:6d}  "
                f"return/episode {last['episode_return_mean']}  defenders win {last['defenders_win']}  "
                f"{last['seconds']} s",
                flush=True,
            )
    if a.json:
        print(json.dumps(last))
    algo.stop()
    ray.shutdown()


if __name__ == "__main__":
    main()
