"""Relayed neighbour states: an agent's neighbours are what it senses plus what the teammates
it communicates with sense (``AttentionGainConfig.relay_teammates``).

On ``simple_tag_3v3`` observations (``tokens.PursuitEvasionLayout``) each agent senses the other
agents within 1 m. With the relay, agent a also receives, from every teammate b it senses within
``comm_radius`` (all it senses when ``comm_radius`` is None), b's relative observation of every
other entity, and expresses it relative to itself: position = (p_b - p_a, from a's own block of
b) + (p_e - p_b, from b's block of e), velocity as b observed it. An entity is kept once: from
a's own observation where a senses it, else from the first such teammate in group order. The
result is an observation of the same layout, with more blocks filled and their flags set, so
the tokens, the gains and the neighbour mask are built from it exactly as from a local one.

It stays strictly local to the communication graph: a's relayed observation reads only a's own
observation and those of the teammates linked to a, so an entity that no agent in a's
communication ball senses cannot change a's action (tests/test_relay.py checks it bit for bit).
Obstacles are always observed and need no relay.
"""

from __future__ import annotations

from typing import Dict, Optional

import torch
from torch import Tensor

BLOCK = 5  # [relative position (2), velocity (2), flag]


class PursuitEvasionRelay:
    """Relays the observations [*batch, n_agents, obs_size] of one group of ``simple_tag_3v3``."""

    def __init__(self, obs_size: int, group: str, group_sizes: Dict[str, int]):
        n_pursuers, n_evaders = group_sizes["pursuer"], group_sizes["evader"]
        members = list(range(n_pursuers)) if group == "pursuer" else list(range(n_pursuers, n_pursuers + n_evaders))
        world = range(n_pursuers + n_evaders)
        self.n_others = len(world) - 1
        self.blocks_start = obs_size - BLOCK * self.n_others
        n = len(members)

        def others(agent):  # an agent's observation lists the other agents in world order
            return [entity for entity in world if entity != agent]

        # teammate_block[a, b]: b's block in a's observation; relay_block[a, b, k]: where the
        # entity of a's block k sits in b's observation (valid unless it is b itself, or a == b).
        teammate_block = torch.zeros(n, n, dtype=torch.long)
        relay_block = torch.zeros(n, n, self.n_others, dtype=torch.long)
        valid = torch.zeros(n, n, self.n_others, dtype=torch.bool)
        for a, agent in enumerate(members):
            for b, mate in enumerate(members):
                if a == b:
                    continue
                teammate_block[a, b] = others(agent).index(mate)
                for k, entity in enumerate(others(agent)):
                    if entity != mate:
                        relay_block[a, b, k] = others(mate).index(entity)
                        valid[a, b, k] = True
        self._indices = (teammate_block, relay_block, valid, ~torch.eye(n, dtype=torch.bool))
        self._indices_on = {}  # device -> the index tensors there, copied once

    def indices_on(self, device: torch.device):
        if device not in self._indices_on:
            self._indices_on[device] = tuple(index.to(device) for index in self._indices)
        return self._indices_on[device]

    def __call__(self, obs: Tensor, comm_radius: Optional[float]) -> Tensor:
        teammate_block, relay_block, valid, linkable = self.indices_on(obs.device)
        blocks = obs[..., self.blocks_start :].unflatten(-1, (self.n_others, BLOCK))  # [*batch, n, K, 5]
        rows = torch.arange(obs.shape[-2], device=obs.device)
        # a's own block of each teammate b: [*batch, n(a), n(b), 5]
        mate = blocks[..., rows[:, None], teammate_block, :]
        link = (mate[..., 4] > 0.5) & linkable
        if comm_radius is not None:
            link = link & (torch.linalg.vector_norm(mate[..., :2], dim=-1) <= comm_radius)
        # b's block of each entity of a's blocks: [*batch, n(a), n(b), K, 5]
        relayed = blocks[..., rows[None, :, None], relay_block, :]
        via = (relayed[..., 4] > 0.5) & valid & link[..., None]
        position = mate[..., None, :2] + relayed[..., :2]
        block = torch.cat([position, relayed[..., 2:4], torch.ones_like(relayed[..., 4:])], dim=-1)
        first = via.to(torch.int8).argmax(dim=-2, keepdim=True)  # the first linked teammate that senses it
        chosen = torch.take_along_dim(block, first[..., None], dim=-3).squeeze(-3)  # [*batch, n, K, 5]
        seen_by_team = via.any(dim=-2)[..., None]
        own = blocks[..., 4:] > 0.5
        merged = torch.where(own, blocks, torch.where(seen_by_team, chosen, torch.zeros_like(blocks)))
        return torch.cat([obs[..., : self.blocks_start], merged.flatten(-2)], dim=-1)
