"""Trains the tag game's defenders with RLlib's PPO on the new API stack, one model shared by
every defender: by default the paper's concept model (``intervene.rllib.ConceptRLModule``: LSTM,
concept layer, IterNorm, trained with the concept loss), or RLlib's default network (``--model
fcnet``, an MLP without concepts, for comparison).

Local (a Ray instance started in-process, the default)::

    pip install ./server/py -r server/py/requirements-torch.txt -r server/py/requirements-rllib.txt
    python server/py/examples/rllib_defenders.py --teams 2v2 --variant hard --iterations 50 --export out/rllib-hard-2v2

``--export DIR`` writes the trained concept model as an ``intervene export`` folder;
``intervene import --from DIR --out CK`` makes a checkpoint of it that ``serve`` and ``eval`` load.

On a Ray cluster, unchanged: install the same packages on every node (the wheel holds the native
game), start the cluster (``ray start --head`` on one node, ``ray start --address HEAD:6379`` on
the others), then on any node run it with the cluster's address and as many env runners as there
are spare CPUs::

    RAY_ADDRESS=auto python server/py/examples/rllib_defenders.py --env-runners 16

``ray.init()`` joins the cluster ``RAY_ADDRESS`` names and starts a local instance otherwise; or
submit it as a Ray job (``ray job submit --address http://HEAD:8265 -- python ...``).

Each iteration prints the environment steps, the defenders' win rate over the last 100 episodes
(the attackers failing to reach the fort), the concept loss and the discrete concept error;
``--json`` prints the last iteration as JSON (the smoke test reads it), ``--metrics FILE`` writes
every iteration as a JSON line. The infos reach RLlib whole: the concepts, their mask, the action
mask, the outcome (the concept loss reads the concepts from them).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import ray
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env

import intervene
from intervene.rllib import concept_ppo_config
from intervene.torch_model import save_export

ENV_NAME = "intervene_tag"


def make_env(config: dict):
    return ParallelPettingZooEnv(intervene.parallel_env(**config))


class WinRate(RLlibCallback):
    """Logs ``defenders_win``: 1 when an episode ended other than by the fort being reached."""

    def on_episode_end(self, *, episode, metrics_logger=None, **kwargs):
        infos = episode.get_infos(-1)
        outcome = next((i.get("outcome") for i in infos.values() if i), None)
        if metrics_logger is not None and outcome is not None:
            metrics_logger.log_value("defenders_win", float(outcome != "fort_reached"), reduce="mean", window=100)


def build_config(a) -> PPOConfig:
    env_config = {"teams": a.teams, "profile": a.profile, "observation_frame": a.frame, "seed": a.seed}
    if a.model == "concept":
        config = concept_ppo_config(ENV_NAME, env_config, variant=a.variant, max_seq_len=a.seq_len,
                                    concept_coef=a.concept_coef)
    else:
        probe = intervene.parallel_env(**env_config)
        agent = probe.possible_agents[0]
        spec = RLModuleSpec(observation_space=probe.observation_space(agent), action_space=probe.action_space(agent),
                            model_config={"fcnet_hiddens": [128, 128]})
        config = (
            PPOConfig()
            .environment(ENV_NAME, env_config=env_config)
            .multi_agent(policies={"defender"}, policy_mapping_fn=lambda agent_id, *args, **kwargs: "defender")
            .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={"defender": spec}))
        )
    return (
        # Short fragments: RLlib 2.60's env runner converts every finished episode of a fragment
        # to numpy again at each step (quadratic in the episodes per fragment), and this game's
        # episodes are short; 256 steps made sampling 5x faster than one 5120-step fragment.
        config.env_runners(num_env_runners=a.env_runners, rollout_fragment_length=a.fragment)
        .training(
            train_batch_size_per_learner=a.batch,
            minibatch_size=min(a.batch, a.minibatch),
            num_epochs=a.epochs,
            # Linear from the start to the end value over --schedule-steps, as intervene train's.
            lr=[[0, a.lr], [a.schedule_steps, a.lr_end]],
            entropy_coeff=[[0, a.entropy], [a.schedule_steps, a.entropy_end]],
            gamma=0.99,
            lambda_=0.95,
            clip_param=0.2,
            grad_clip=10.0,
            grad_clip_by="global_norm",
        )
        .callbacks(WinRate)
        .debugging(seed=a.seed)
    )


def main():
    ap = argparse.ArgumentParser(description="Train the tag game's defenders with RLlib PPO")
    ap.add_argument("--model", choices=("concept", "fcnet"), default="concept")
    ap.add_argument("--variant", choices=("hard", "soft", "base"), default="hard", help="the concept model's variant")
    ap.add_argument("--teams", default="2v2")
    ap.add_argument("--profile", default="sim")
    ap.add_argument("--frame", default="egocentric")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--env-runners", type=int, default=1, help="sampling actors (0: sample in the driver)")
    # The defaults are intervene train's (server/train/src/config.rs) where RLlib has the knob.
    ap.add_argument("--batch", type=int, default=5120, help="env steps per training batch")
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--fragment", type=int, default=256, help="env steps per env runner's sample call")
    ap.add_argument("--minibatch", type=int, default=1600, help="agent steps per minibatch")
    ap.add_argument("--lr", type=float, default=1e-3, help="learning rate at the start")
    ap.add_argument("--lr-end", type=float, default=1e-4)
    ap.add_argument("--entropy", type=float, default=0.1, help="entropy coefficient at the start")
    ap.add_argument("--entropy-end", type=float, default=0.01)
    ap.add_argument("--schedule-steps", type=int, default=5_000_000, help="env steps of the linear schedules")
    ap.add_argument("--seq-len", type=int, default=50, help="the concept model's training chunk length")
    ap.add_argument("--concept-coef", type=float, default=10.0)
    ap.add_argument("--export", default=None, help="write the trained concept model as an export folder here")
    ap.add_argument("--metrics", default=None, help="append every iteration's figures here, one JSON line each")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--num-cpus", type=int, default=None, help="CPUs of a local Ray instance")
    ap.add_argument("--json", action="store_true", help="print the last iteration's figures as JSON")
    a = ap.parse_args()

    register_env(ENV_NAME, make_env)
    # RAY_ADDRESS (a cluster) when set, else a new local instance ("local": never a cluster that
    # another program left running on this machine).
    if os.environ.get("RAY_ADDRESS"):
        ray.init(include_dashboard=False)
    else:
        ray.init(address="local", num_cpus=a.num_cpus, include_dashboard=False)
    algo = build_config(a).build_algo()
    last = {}
    metrics = open(a.metrics, "a") if a.metrics else None
    start = time.time()
    for it in range(1, a.iterations + 1):
        r = algo.train()
        runners = r.get("env_runners", {})
        learner = r.get("learners", {}).get("defender", {})
        last = {
            "iteration": it,
            "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)),
            "episodes": int(runners.get("num_episodes_lifetime", 0)),
            "episode_return_mean": runners.get("episode_return_mean"),
            "defenders_win": runners.get("defenders_win"),
            "concept_loss": _number(learner.get("concept_loss")),
            "discrete_concept_error": _number(learner.get("discrete_concept_error")),
            "seconds": round(time.time() - start, 1),
        }
        if metrics is not None:
            metrics.write(json.dumps(last) + "\n")
            metrics.flush()
        if not a.json:
            print(
                f"iter {it:3d}  steps {last['env_steps']:8d}  episodes {last['episodes']:6d}  "
                f"return/episode {last['episode_return_mean']}  defenders win {last['defenders_win']}  "
                f"concept loss {last['concept_loss']}  concept error {last['discrete_concept_error']}  "
                f"{last['seconds']} s",
                flush=True,
            )
    if a.export and a.model == "concept":
        save_export(algo.get_module("defender").net, a.export)
        last["export"] = a.export
    if a.json:
        print(json.dumps(last))
    algo.stop()
    ray.shutdown()


def _number(x):
    """A learner metric as a float (RLlib may hand back a tensor or a numpy scalar)."""
    return None if x is None else float(x)


if __name__ == "__main__":
    main()
