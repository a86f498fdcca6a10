"""The paper's concept policy model in RLlib (new API stack): an RLModule, its concept loss and the
connector that feeds the oracle's concepts to it (paper Section 4, appendices D and E).

- ``ConceptRLModule``: the network of ``torch_model.ConceptPolicy`` (FC, FC, LSTM, bottleneck,
  IterNorm, group softmax, policy and value heads) as a stateful ``TorchRLModule`` with
  ``ValueFunctionAPI``. Its recurrent state is ``{"h", "c"}``; RLlib cuts episodes into
  ``max_seq_len`` chunks and replays each from the state it stored. IterNorm whitens with the
  statistics of the chunk's real steps (the zero padding stays out) and updates its running ones
  in ``forward_train``, and uses the running ones when acting and in the advantage pass, as
  ``intervene train`` does in its rollouts and updates. Its weights are an ``intervene export``
  folder's (``module.net`` is the ``ConceptPolicy``; ``save_export(module.net, DIR)`` then
  ``intervene import --from DIR --out CK`` serves it in the dashboard).
- ``AddConceptsFromInfos``: a learner connector that moves ``infos[agent]["concepts"]`` and
  ``["concept_mask"]`` (the env's full layout) of every step into the train batch, so that the
  infos keep the concepts and the loss reads them (RLlib zero-pads them with the other columns).
- ``ConceptPPOTorchLearner``: RLlib's PPO loss plus ``concept_coef`` x the concept loss of
  ``train_mappo.concept_loss`` (focal on the discrete groups, squared error on continuous nodes,
  summed over the nodes the mask marks valid, averaged over the batch's real steps); it logs
  ``concept_loss`` and ``discrete_concept_error`` per module.

What differs from ``intervene train``: RLlib's PPO (its GAE on raw values, a squared value loss
clipped at ``vf_clip_param``, no ValueNorm, the loss over every step rather than alive ones).

Use ``concept_ppo_config`` (or the three pieces in a config of your own)::

    config = concept_ppo_config(env_config={"teams": "2v2"}, variant="hard")
    algo = config.build_algo()

``examples/rllib_defenders.py`` trains it; ``tests/test_rllib_smoke.py`` checks it.
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np
import torch
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis.value_function_api import ValueFunctionAPI
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.core.rl_module.torch import TorchRLModule

from .torch_model import ConceptPolicy
from .train_mappo import concept_loss, discrete_error, discrete_nodes, model_config

__all__ = [
    "CONCEPTS",
    "CONCEPT_MASK",
    "ConceptRLModule",
    "AddConceptsFromInfos",
    "ConceptPPOTorchLearner",
    "concept_module_spec",
    "concept_ppo_config",
]

# The train batch's columns of the oracle's concepts and their mask (the env's full layout).
CONCEPTS = "concepts"
CONCEPT_MASK = "concept_mask"
# The forward_train output of the predicted concepts (the model's layout, [B, T, j]).
PREDICTED = "predicted_concepts"


class ConceptRLModule(TorchRLModule, ValueFunctionAPI):
    """The concept policy as an RLModule. ``model_config``: ``intervene`` (an export folder's
    ``config.json`` document, as ``train_mappo.model_config`` makes), ``max_seq_len`` (the chunk
    length of training sequences), ``concept_coef`` and ``focal_gamma`` (read by the learner)."""

    def setup(self):
        cfg = self.model_config["intervene"]
        obs_len = cfg["model"]["obs_len"]
        if self.observation_space is not None and tuple(self.observation_space.shape) != (obs_len,):
            raise ValueError(f"the env's observations are {self.observation_space.shape}, the model's ({obs_len},)")
        self.net = ConceptPolicy(cfg)
        schema = cfg["schema"]
        # Plain tensors, not buffers: the state dict stays the export's.
        self.full_index = torch.as_tensor(schema["full_index"], dtype=torch.long)
        self.discrete = discrete_nodes(schema)

    def get_initial_state(self) -> Dict[str, np.ndarray]:
        h = np.zeros(self.net.hidden, np.float32)
        return {"h": h, "c": h.copy()}

    def _trunk(self, batch: Dict[str, Any], train: bool):
        """``(head_in [B, T, k], concepts [B, T, j] or None, state_out)``."""
        obs = batch[Columns.OBS]
        b, t = obs.shape[0], obs.shape[1]
        state = batch[Columns.STATE_IN]
        # RLlib replays each chunk from its stored state; no episode starts inside one.
        starts = torch.zeros(b, t, dtype=obs.dtype, device=obs.device)
        z, (h, c) = self.net.encode(obs, starts, (state["h"], state["c"]))
        rows = None
        if train and Columns.LOSS_MASK in batch:
            rows = batch[Columns.LOSS_MASK].reshape(-1).bool()
        z = self.net.norm.whiten(z, batch_statistics=train, rows=rows)
        concepts, _applied, head_in = self.net.concept_layer(z)
        unflat = lambda x: None if x is None else x.reshape(b, t, -1)  # noqa: E731
        return unflat(head_in), unflat(concepts), {"h": h, "c": c}

    def _forward(self, batch: Dict[str, Any], **kwargs) -> Dict[str, Any]:
        head_in, _concepts, state = self._trunk(batch, train=False)
        return {Columns.ACTION_DIST_INPUTS: self.net.policy(head_in), Columns.STATE_OUT: state}

    def _forward_train(self, batch: Dict[str, Any], **kwargs) -> Dict[str, Any]:
        head_in, concepts, state = self._trunk(batch, train=True)
        out = {
            Columns.ACTION_DIST_INPUTS: self.net.policy(head_in),
            Columns.STATE_OUT: state,
            Columns.EMBEDDINGS: head_in,
        }
        if concepts is not None:
            out[PREDICTED] = concepts
        return out

    def compute_values(self, batch: Dict[str, Any], embeddings: Optional[Any] = None):
        if embeddings is None:
            embeddings, _concepts, _state = self._trunk(batch, train=False)
        return self.net.value(embeddings).squeeze(-1)


class AddConceptsFromInfos(ConnectorV2):
    """Learner connector: the oracle's concepts and mask of every step, from the infos, as the
    train batch's ``concepts`` and ``concept_mask`` columns (one row per observation, as
    ``AddObservationsFromEpisodesToBatch`` adds them)."""

    def __call__(self, *, rl_module, batch, episodes, explore=None, shared_data=None, **kwargs):
        if CONCEPTS in batch:
            return batch
        for episode in self.single_agent_episode_iterator(episodes, agents_that_stepped_only=False):
            n = len(episode)
            infos = episode.get_infos(slice(0, n))
            try:
                concepts = np.stack([np.asarray(i["concepts"], np.float32) for i in infos])
                masks = np.stack([np.asarray(i["concept_mask"], np.float32) for i in infos])
            except (KeyError, TypeError) as e:
                raise ValueError(
                    f"agent {episode.agent_id!r}: an info without 'concepts' or 'concept_mask' ({e!r}); "
                    "the concept loss needs intervene's infos unchanged"
                ) from None
            self.add_n_batch_items(batch, CONCEPTS, items_to_add=concepts, num_items=n, single_agent_episode=episode)
            self.add_n_batch_items(batch, CONCEPT_MASK, items_to_add=masks, num_items=n, single_agent_episode=episode)
        return batch


class ConceptPPOTorchLearner(PPOTorchLearner):
    """PPO's loss plus the concept loss (``concept_coef`` in the module's model_config)."""

    def compute_loss_for_module(self, *, module_id, config, batch, fwd_out):
        total = super().compute_loss_for_module(module_id=module_id, config=config, batch=batch, fwd_out=fwd_out)
        predicted = fwd_out.get(PREDICTED)
        if predicted is None:
            return total
        module = self.module[module_id].unwrapped()
        mc = module.model_config
        j = predicted.shape[-1]
        index = module.full_index.to(predicted.device)
        oracle = batch[CONCEPTS].index_select(-1, index).reshape(-1, j)
        valid = batch[CONCEPT_MASK].index_select(-1, index).reshape(-1, j)
        pred = predicted.reshape(-1, j)
        if Columns.LOSS_MASK in batch:
            rows = batch[Columns.LOSS_MASK].reshape(-1).bool()
            pred, oracle, valid = pred[rows], oracle[rows], valid[rows]
        discrete = module.discrete.to(pred.device)
        concept = concept_loss(pred, oracle, valid, discrete, mc.get("focal_gamma", 2.0))
        with torch.no_grad():
            error = discrete_error(pred, oracle, valid, module.net.schema)
        self.metrics.log_dict({"concept_loss": concept, "discrete_concept_error": error}, key=module_id, window=1)
        return total + mc.get("concept_coef", 10.0) * concept


def concept_module_spec(observation_space, action_space, variant: str, teams: str, max_seq_len: int = 50,
                        concept_coef: float = 10.0, focal_gamma: float = 2.0,
                        observation_frame: str = "egocentric") -> RLModuleSpec:
    """An RLModuleSpec of a fresh ``variant`` model (hard, soft, base) for ``teams``."""
    cfg = model_config(variant, teams, int(observation_space.shape[0]))
    cfg["model"]["observation_frame"] = observation_frame
    return RLModuleSpec(
        module_class=ConceptRLModule,
        observation_space=observation_space,
        action_space=action_space,
        model_config={
            "intervene": cfg,
            "max_seq_len": max_seq_len,
            "concept_coef": concept_coef,
            "focal_gamma": focal_gamma,
        },
    )


def concept_ppo_config(env: str, env_config: dict, variant: str = "hard", max_seq_len: int = 50,
                       concept_coef: float = 10.0, module_id: str = "defender") -> PPOConfig:
    """A PPOConfig with one ``ConceptRLModule`` shared by every defender, its learner and its
    connector, for the registered env ``env`` (an ``intervene.parallel_env`` of ``env_config`` in
    RLlib's ``ParallelPettingZooEnv``). Add ``.training(...)``, ``.env_runners(...)`` as usual."""
    import intervene

    probe = intervene.parallel_env(**env_config)
    agent = probe.possible_agents[0]
    spec = concept_module_spec(
        probe.observation_space(agent), probe.action_space(agent), variant, env_config.get("teams", "2v2"),
        max_seq_len=max_seq_len, concept_coef=concept_coef,
        observation_frame=env_config.get("observation_frame", "egocentric"),
    )
    return (
        PPOConfig()
        .environment(env, env_config=env_config)
        .multi_agent(policies={module_id}, policy_mapping_fn=lambda agent_id, *a, **k: module_id)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={module_id: spec}))
        .learners(learner_class=ConceptPPOTorchLearner, learner_connector=lambda *spaces: AddConceptsFromInfos())
    )
