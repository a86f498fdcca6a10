"""A numpy PORT of FortAttack v1's step, the benchmark's yardstick. It is NOT the original.

The original (Deka & Sycara's ``gym_fortattack`` on OpenAI's multiagent-particle-envs, gym 0.14
era) is not on PyPI and could not be fetched here. This port follows the public description in
``shared/spec/fortattack-reference.md`` (sections 2-10) and keeps the original's *shape of
computation*, which is what sets its speed: one Python object per agent, Python loops over agents
and over agent pairs for contact forces (multiagent-particle-envs' ``World.step``), the laser's
point-in-triangle test by a 3x3 pseudo-inverse per shooter and target, and observation and reward
lists built per agent. Its numbers are the reference's: walls (-1, 1, -0.8, 0.8), fort (0, 0.8)
radius 0.15, agent radius 0.05, dt 0.1, damping 0.25, accel 3, max speed 3, contact stiffness 100,
rotation 0.17 rad, laser range 0.8 and full angle pi/4, 100 steps; 8 discrete actions.

API as in gym 0.14: ``reset() -> obs_n``; ``step(action_n) -> (obs_n, reward_n, done, info)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FortAttackPort"]


class _State:
    def __init__(self):
        self.p_pos = np.zeros(2)
        self.p_vel = np.zeros(2)
        self.p_ang = 0.0


class _Action:
    def __init__(self):
        self.u = np.zeros(3)  # fx, fy, rot
        self.shoot = False


class _Agent:
    def __init__(self, name: str, attacker: bool):
        self.name = name
        self.attacker = attacker
        self.size = 0.05
        self.initial_mass = 1.0
        self.accel = 3.0
        self.max_speed = 3.0
        self.max_rot = 0.17
        self.shootRad = 0.8
        self.shootWin = np.pi / 4
        self.state = _State()
        self.action = _Action()
        self.alive = True
        self.justDied = False
        self.hit = self.wasHit = False
        self.numHit = self.numWasHit = 0
        self.prevDist = None

    @property
    def mass(self):
        return self.initial_mass


class _World:
    def __init__(self, n_guards: int, n_attackers: int):
        self.dt = 0.1
        self.damping = 0.25
        self.contact_force = 100.0
        self.contact_margin = 1e-10
        self.wall_pos = (-1.0, 1.0, -0.8, 0.8)
        self.doorLoc = np.array([0.0, 0.8])
        self.fortDim = 0.15
        self.max_time_steps = 100
        self.agents = [_Agent(f"agent {i + 1}", i >= n_guards) for i in range(n_guards + n_attackers)]
        self.time_step = 0

    @property
    def alive_agents(self):
        return [a for a in self.agents if a.alive]

    def step(self):
        self.apply_laser_effect()
        alive = self.alive_agents
        p_force = [None] * len(alive)
        p_force = self.apply_action_force(alive, p_force)
        p_force = self.apply_environment_force(alive, p_force)
        p_force = self.apply_wall_force(alive, p_force)
        self.integrate_state(alive, p_force)

    def apply_action_force(self, agents, p_force):
        for i, a in enumerate(agents):
            p_force[i] = a.action.u[:2].copy()
        return p_force

    def get_collision_force(self, a, b):
        delta_pos = a.state.p_pos - b.state.p_pos
        dist = np.sqrt(np.sum(np.square(delta_pos)))
        dist_min = a.size + b.size
        k = self.contact_margin
        penetration = np.logaddexp(0, -(dist - dist_min) / k) * k
        force = self.contact_force * delta_pos / max(dist, 1e-12) * penetration
        return force, -force

    def apply_environment_force(self, agents, p_force):
        for a, ea in enumerate(agents):
            for b, eb in enumerate(agents):
                if b <= a:
                    continue
                fa, fb = self.get_collision_force(ea, eb)
                p_force[a] = p_force[a] + fa
                p_force[b] = p_force[b] + fb
        return p_force

    def apply_wall_force(self, agents, p_force):
        xmin, xmax, ymin, ymax = self.wall_pos
        k = self.contact_margin
        for i, a in enumerate(agents):
            x, y = a.state.p_pos
            d = np.array([x - a.size - xmin, xmax - x - a.size, y - a.size - ymin, ymax - y - a.size])
            pen = np.logaddexp(0, -d / k) * k
            p_force[i] = p_force[i] + self.contact_force * np.array([pen[0] - pen[1], pen[2] - pen[3]])
        return p_force

    def integrate_state(self, agents, p_force):
        for i, a in enumerate(agents):
            a.state.p_vel = a.state.p_vel * (1 - self.damping)
            a.state.p_vel = a.state.p_vel + (p_force[i] / a.mass) * self.dt
            speed = np.sqrt(np.square(a.state.p_vel[0]) + np.square(a.state.p_vel[1]))
            if speed > a.max_speed:
                a.state.p_vel = a.state.p_vel / speed * a.max_speed
            a.state.p_ang += a.action.u[2] % (2 * np.pi)
            a.state.p_pos = a.state.p_pos + a.state.p_vel * self.dt

    @staticmethod
    def get_tri_pts_arr(a):
        ang = a.state.p_ang
        pt1 = a.state.p_pos + a.size * np.array([np.cos(ang), np.sin(ang)])
        pt2 = pt1 + a.shootRad * np.array([np.cos(ang + a.shootWin / 2), np.sin(ang + a.shootWin / 2)])
        pt3 = pt1 + a.shootRad * np.array([np.cos(ang - a.shootWin / 2), np.sin(ang - a.shootWin / 2)])
        return np.array([pt1, pt2, pt3]).T

    @staticmethod
    def laser_hit(tri, target):
        a = np.vstack([tri, np.ones(3)])
        b = np.array([target.state.p_pos[0], target.state.p_pos[1], 1.0])
        bary = np.linalg.pinv(a) @ b
        return bool(np.all(bary >= 0))

    def apply_laser_effect(self):
        alive = self.alive_agents
        for a in alive:
            a.hit = a.wasHit = False
        for a in alive:
            if a.action.shoot:
                tri = self.get_tri_pts_arr(a)
                for b in alive:
                    if b.attacker != a.attacker and self.laser_hit(tri, b):
                        a.hit = True
                        a.numHit += 1
                        b.wasHit = True
                        b.numWasHit += 1
        for a in self.agents:
            if not a.alive:
                a.justDied = False
        for a in alive:
            if a.wasHit:
                a.alive = False
                a.justDied = True


class FortAttackPort:
    """FortAttack v1 (guards vs attackers, both given actions), gym 0.14-style; see the module doc."""

    def __init__(self, n_guards: int = 5, n_attackers: int = 5, seed: int = 0):
        self.world = _World(n_guards, n_attackers)
        self.n_guards = n_guards
        self.n = n_guards + n_attackers
        self.np_random = np.random.RandomState(seed)

    def reset(self):
        w = self.world
        xmin, xmax, ymin, ymax = w.wall_pos
        for a in w.agents:
            a.alive, a.justDied, a.hit, a.wasHit = True, False, False, False
            a.numHit = a.numWasHit = 0
            if a.attacker:
                a.state.p_pos = np.array([self.np_random.uniform(xmin, xmax), self.np_random.uniform(ymin, 0.8 * ymin)])
                a.state.p_ang = np.pi / 2
            else:
                a.state.p_pos = np.array(
                    [self.np_random.uniform(-0.8 * w.fortDim / 2, 0.8 * w.fortDim / 2), self.np_random.uniform(0.8 * ymax, ymax)]
                )
                a.state.p_ang = 3 * np.pi / 2
            a.state.p_vel = np.zeros(2)
        w.time_step = 0
        return [self._observation(a) for a in w.agents]

    def _set_action(self, index: int, agent):
        agent.action.u = np.zeros(3)
        agent.action.shoot = False
        if index == 1:
            agent.action.u[0] = +1.0
        elif index == 2:
            agent.action.u[0] = -1.0
        elif index == 3:
            agent.action.u[1] = +1.0
        elif index == 4:
            agent.action.u[1] = -1.0
        elif index == 5:
            agent.action.u[2] = +agent.max_rot
        elif index == 6:
            agent.action.u[2] = -agent.max_rot
        elif index == 7:
            agent.action.shoot = True
        agent.action.u[:2] *= agent.accel

    def step(self, action_n):
        w = self.world
        for a, act in zip(w.agents, action_n):
            self._set_action(int(act), a)
        w.step()
        obs_n, reward_n, info = [], [], {"n": []}
        for a in w.agents:
            obs_n.append(self._observation(a))
            reward_n.append(self._reward(a))
            info["n"].append({})
        done = self._done()
        w.time_step += 1
        return obs_n, reward_n, done, info

    @staticmethod
    def _observation(a):
        s = a.state
        return np.array([float(a.alive), s.p_pos[0], s.p_pos[1], s.p_ang, s.p_vel[0], s.p_vel[1]])

    def _reached(self):
        w = self.world
        return any(
            a.alive and np.sqrt(np.sum(np.square(a.state.p_pos - w.doorLoc))) < w.fortDim for a in w.agents if a.attacker
        )

    def _reward(self, a):
        w = self.world
        if not (a.alive or a.justDied):
            return 0.0
        d = np.sqrt(np.sum(np.square(a.state.p_pos - w.doorLoc)))
        n_alive_attackers = sum(1 for b in w.agents if b.attacker and b.alive)
        r = 0.0
        if a.attacker:
            if a.prevDist is not None:
                r += 2 * (a.prevDist - d)
            if d < w.fortDim:
                r += 10
            if a.action.shoot:
                r -= 1
            if a.hit:
                r += 3
            if a.wasHit:
                r -= 3
            if n_alive_attackers == 0:
                r -= 10
        else:
            if a.prevDist is not None:
                if a.prevDist <= 0.3 < d:
                    r -= 1
                elif d <= 0.3 < a.prevDist:
                    r += 1
            if self._reached():
                r -= 10
            if a.action.shoot:
                r -= 0.1
            if a.hit:
                r += 3
            if a.wasHit:
                r -= 3
            if n_alive_attackers == 0:
                r += 10
        a.prevDist = d
        return r

    def _done(self):
        w = self.world
        if self._reached():
            return True
        if all(not a.alive for a in w.agents if a.attacker):
            return True
        return w.time_step == w.max_time_steps - 1
