"""Push-T fixtures from the reference tools. For now: numpy's legacy RandomState streams and the
diffusion_policy reset states they give (PushTEnv.reset draws
[randint(50, 450), randint(50, 450), randint(100, 400), randint(100, 400), randn() * 2 pi - pi]).

trajectories.json (trajectory_cases): episodes of gym-pusht 0.1.8 itself (pymunk 6.11.1), each a
reset_state applied with env.reset(options={"reset_to_state": ...}) (agent position, block position,
then block angle, then one space.step) and a list of actions run with env.step (float32 targets;
the values stored are those float32s widened to f64, exactly what the PD law used). states[0] is
after the reset, states[i + 1] after actions[i]: agent position and velocity, block body origin,
raw (unwrapped) angle, CoG velocity and angular velocity, gym's coverage, reward, n_contacts
(= ceil(contact points summed over the step's 10 sub-steps / 1000), so 0 or 1), the raw sum
n_contact_points, and success (gym's info["is_success"]; reset always reports False and no reward,
so states[0].reward is step's formula clip(coverage / 0.95, 0, 1)). Episodes: diffusion_policy
reset states, hand-made contact-rich states (agent beside / inside the block, block at walls and
in corners, near the goal), closed-loop pushes, random walks, uniform random targets, 3 long ones.
A few episodes also carry "substeps": the same fields after every physics sub-step (substeps[10 i + 9]
equals states[i + 1]), from a hand-written copy of env.step's loop that is asserted to match env.step.
Floats are Python reprs (exact); a fixed numpy Generator seed and a child process with a fixed
heap layout (write_trajectories_deterministic: GEOS coverage bits depend on heap addresses) make
the file byte-identical run to run.

    python -m venv /tmp/pusht_venv && /tmp/pusht_venv/bin/pip install -r tests/golden/requirements-pusht.txt
    /tmp/pusht_venv/bin/python tests/golden/generate_pusht.py
"""
import json
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "fixtures", "pusht")


def dp_reset_state(seed):
    rs = np.random.RandomState(seed=seed)
    return [
        int(rs.randint(50, 450)),
        int(rs.randint(50, 450)),
        int(rs.randint(100, 400)),
        int(rs.randint(100, 400)),
        float(rs.randn() * 2 * np.pi - np.pi),
    ]


def coverage_cases():
    """gym-pusht's own _get_coverage (shapely) and keypoints on block poses set directly, no
    physics; the pose is the body origin (pymunk's `position`) and angle."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    from gym_pusht.envs.pusht import PushTEnv

    env = PushTEnv(obs_type="state")
    env._setup()
    rng = np.random.default_rng(3)
    cases = []
    poses = [(256.0, 256.0, np.pi / 4), (256.0, 300.0, 0.0), (0.0, 0.0, 0.0)]
    for _ in range(150):
        poses.append((rng.uniform(150, 360), rng.uniform(150, 360), rng.uniform(-np.pi, np.pi)))
    for _ in range(50):  # near the goal, where success is decided
        poses.append((256 + rng.normal(0, 4), 256 + rng.normal(0, 4), np.pi / 4 + rng.normal(0, 0.05)))
    for x, y, a in poses:
        # Angle first, then position: the body origin is then exactly (x, y) (pymunk's position
        # setter keeps the centre of gravity where the current rotation puts it).
        env.block.angle = float(a)
        env.block.position = (float(x), float(y))
        origin = env.block.position
        cases.append({"pose": [float(origin[0]), float(origin[1]), float(env.block.angle)],
                      "coverage": float(env._get_coverage()),
                      "keypoints": env.get_keypoints(env._block_shapes).ravel().tolist()})
    return cases


TRAJ_SEED = 20250417  # numpy Generator seed for every random choice in trajectory_cases()


def _pair(v):
    return [float(v[0]), float(v[1])]


def _body_state(env):
    """Agent and block as pymunk reports them: agent position/velocity, block body origin
    (`position`), raw angle (not wrapped), velocity of the centre of gravity, angular velocity."""
    a, b = env.agent, env.block
    return {"agent": _pair(a.position), "agent_vel": _pair(a.velocity),
            "block": [float(b.position[0]), float(b.position[1]), float(b.angle)],
            "block_vel": _pair(b.velocity), "block_w": float(b.angular_velocity)}


def _reset_state_for_origin(ox, oy, th):
    """reset_to_state [bx, by, th] whose body origin after gym-pusht's position-then-angle set is
    about (ox, oy): origin = (bx, by) + (0, 45) - R(th) (0, 45). Only used to place things."""
    return ox - 45.0 * np.sin(th), oy - 45.0 + 45.0 * np.cos(th)


def _block_world(origin, th, local):
    c, s = np.cos(th), np.sin(th)
    return np.array([origin[0] + c * local[0] - s * local[1], origin[1] + s * local[0] + c * local[1]])


def _beside(ox, oy, th, local, normal, gap):
    """reset_to_state with the block origin at about (ox, oy), angle th, and the agent centre
    15 + gap from the block point `local` along the local outward `normal` (gap < 0: overlap)."""
    p = _block_world((ox, oy), th, local)
    n = _block_world((0.0, 0.0), th, normal)
    agent = p + n * (15.0 + gap)
    bx, by = _reset_state_for_origin(ox, oy, th)
    return [float(agent[0]), float(agent[1]), float(bx), float(by), float(th)]


def _cog(env):
    return np.array(env.block.local_to_world(env.block.center_of_gravity))


def _unit(v):
    n = float(np.hypot(v[0], v[1]))
    return v / n if n > 1e-9 else np.array([0.0, 0.0])


# Closed-loop target makers: (env, rng) -> target (float64; made float32 before env.step).
def _p_push_cog(overshoot, noise):
    """Aim at the block's centre of gravity from the agent's side, `overshoot` beyond it."""
    def f(env, rng):
        a, c = np.array(env.agent.position), _cog(env)
        return c + _unit(c - a) * overshoot + rng.normal(0.0, noise, 2)
    return f


def _p_push_point(local, overshoot, noise):
    """Aim at a point of the block (body coordinates, e.g. a bar end), `overshoot` beyond it."""
    def f(env, rng):
        a = np.array(env.agent.position)
        p = np.array(env.block.local_to_world(local))
        return p + _unit(p - a) * overshoot + rng.normal(0.0, noise, 2)
    return f


def _p_push_dir(direction, lead, noise):
    """Target `lead` px ahead of the agent in a fixed world direction (into a wall, a rotation)."""
    d = _unit(np.array(direction, dtype=np.float64))
    def f(env, rng):
        return np.array(env.agent.position) + d * lead + rng.normal(0.0, noise, 2)
    return f


def _p_random_walk(sigma, bias):
    """Random target near the agent, drifting `bias` px per action towards the block's CoG."""
    def f(env, rng):
        a = np.array(env.agent.position)
        return a + _unit(_cog(env) - a) * bias + rng.normal(0.0, sigma, 2)
    return f


def _p_uniform():
    def f(env, rng):
        return rng.uniform(0.0, 512.0, 2)
    return f


def _p_to_goal(env, rng):
    """Crude pusher: get behind the block's CoG (as seen from the goal), then push it goalwards."""
    a, c = np.array(env.agent.position), _cog(env)
    goal = np.array(env.get_goal_pose_body(env.goal_pose).local_to_world((0, 45)))
    d = _unit(goal - c)
    behind = c - d * 70.0
    if np.hypot(*(a - behind)) > 25.0 and np.dot(a - c, d) > -40.0:
        side = np.array([-d[1], d[0]])
        side = side if np.dot(a - c, side) >= 0 else -side
        return behind + side * 50.0 + rng.normal(0.0, 3.0, 2)  # go round, not through
    return c + d * 40.0 + rng.normal(0.0, 3.0, 2)


def _p_nudge(local, lead):
    """Target only `lead` px from the agent, towards a block point (None: the CoG): slow pushes."""
    def f(env, rng):
        a = np.array(env.agent.position)
        p = _cog(env) if local is None else np.array(env.block.local_to_world(local))
        return a + _unit(p - a) * lead
    return f


def _p_mixed_long():
    """Every 8 actions a new phase, drawn from rng: push the block towards the goal, push a
    random point of its outline, or random-walk next to it. Keeps the agent at the block."""
    mem = {"i": 0, "phase": None}
    outline = [(-60, 0), (0, 0), (60, 0), (60, 15), (60, 30), (30, 30), (15, 60), (15, 120),
               (0, 120), (-15, 120), (-15, 60), (-30, 30), (-60, 30), (-60, 15)]

    def f(env, rng):
        if mem["i"] % 8 == 0:
            k = int(rng.integers(0, 3))
            mem["phase"] = (k, outline[int(rng.integers(0, len(outline)))])
        mem["i"] += 1
        k, local = mem["phase"]
        if k == 0:
            return _p_to_goal(env, rng)
        if k == 1:
            return _p_push_point(local, 25.0, 2.0)(env, rng)
        return _p_random_walk(15.0, 10.0)(env, rng)
    return f


def _p_fixed(target):
    def f(env, rng):
        return np.array(target, dtype=np.float64)
    return f


def _trajectory_specs():
    """(name, kind, reset_state, target maker, number of actions, record substeps)."""
    specs = []
    # diffusion_policy reset states: the agent first travels to the block, then pushes.
    for seed in [0, 1, 2, 3, 4, 5] + list(range(100000, 100010)):
        st = [float(v) for v in dp_reset_state(seed)]
        specs.append((f"dp{seed}_push", "push", st, _p_push_cog(40.0, 4.0), 16, False))
    # The two scenarios of docs/pusht-physics.md section 12 (same reset, same constant action).
    specs.append(("doc_stem_push", "push", [256.0, 450.0, 256.0, 300.0, 0.0], _p_fixed((256, 300)), 15, True))
    specs.append(("doc_inner_corner", "push", [290.0, 360.0, 256.0, 300.0, 0.0], _p_fixed((240, 300)), 15, True))
    z = 0.0
    # Hand-made contact-rich states, block at angle 0 (origin = reset (bx, by) exactly).
    specs += [
        ("bar_top_push", "push", _beside(256, 200, z, (0, 0), (0, -1), 1.0), _p_push_dir((0, 1), 40, 2), 15, False),
        ("bar_top_end_rotate", "rotate", _beside(256, 200, z, (50, 0), (0, -1), 0.5), _p_push_dir((0, 1), 35, 2), 15, False),
        ("bar_under_end_rotate", "rotate", _beside(230, 220, z, (-48, 30), (0, 1), 0.5), _p_push_dir((0, -1), 35, 2), 15, False),
        ("bar_side_push", "push", _beside(260, 240, z, (60, 15), (1, 0), 1.0), _p_push_dir((-1, 0), 40, 2), 15, False),
        ("stem_side_push", "rotate", _beside(250, 200, z, (15, 90), (1, 0), 1.0), _p_push_dir((-1, 0), 40, 2), 15, False),
        ("stem_tip_push", "push", _beside(256, 240, z, (0, 120), (0, 1), 0.5), _p_push_cog(50, 3), 15, False),
        ("inner_corner_push", "push", [256 + 29.0, 250 + 44.0, 256.0, 250.0, 0.0], _p_push_cog(40, 3), 15, False),
        ("inner_corner_left", "push", [256 - 29.0, 250 + 44.0, 256.0, 250.0, 0.0], _p_push_dir((1, -1), 40, 3), 15, False),
        ("overlap_stem", "overlap", _beside(256, 250, z, (15, 70), (1, 0), -8.0), _p_push_cog(30, 3), 12, False),
        ("overlap_bar", "overlap", _beside(256, 250, z, (20, 0), (0, -1), -5.0), _p_push_cog(30, 3), 12, False),
        ("overlap_deep_center", "overlap", [256.0, 300.0, 256.0, 250.0, 0.0], _p_push_dir((1, 0.3), 30, 3), 12, False),
    ]
    # Rotated blocks.
    specs += [
        ("rot45_stem_push", "push", _beside(300, 250, np.pi / 4, (15, 80), (1, 0), 0.5), _p_push_cog(40, 3), 15, False),
        ("rot90_bar_end", "rotate", _beside(280, 260, np.pi / 2, (55, 0), (0, -1), 0.5), _p_push_point((55, 0), 30, 2), 15, False),
        ("rotm2_bar_side", "push", _beside(250, 280, -2.0, (-60, 15), (-1, 0), 1.0), _p_push_cog(40, 3), 15, False),
        ("rot28_stem_tip", "push", _beside(240, 230, 2.8, (0, 120), (0, 1), 0.5), _p_push_point((0, 45), 40, 3), 15, False),
        ("rotm07_inner_corner", "push", _beside(260, 260, -0.7, (15, 30), (1, 1), -1.0), _p_push_cog(30, 3), 15, False),
    ]
    # Walls and corners (wall faces at 7 and 504); squeezes give agent + wall arbiters at once.
    specs += [
        ("wall_top_squeeze", "wall", _beside(256, 12, z, (0, 120), (0, 1), 0.5), _p_push_dir((0, -1), 40, 2), 15, True),
        ("wall_top_touching", "wall", _beside(200, 6, z, (10, 120), (0, 1), 1.0), _p_push_dir((0.2, -1), 30, 2), 15, False),
        ("wall_left_squeeze", "wall", _beside(68, 250, z, (60, 15), (1, 0), 0.5), _p_push_dir((-1, 0), 40, 2), 15, False),
        ("wall_left_stem_first", "wall", _beside(132, 300, np.pi / 2, (0, 0), (0, -1), 0.5), _p_push_dir((-1, 0.1), 40, 2), 15, False),
        ("wall_bottom_squeeze", "wall", _beside(300, 502, np.pi, (0, 120), (0, 1), 0.5), _p_push_dir((0, 1), 40, 2), 15, False),
        ("wall_right_rotate", "wall", _beside(440, 250, -np.pi / 2, (-55, 0), (0, -1), 0.5), _p_push_dir((1, 0.3), 35, 2), 15, False),
        ("corner_top_left", "corner", _beside(70, 10, z, (15, 60), (1, 0), 0.5), _p_push_dir((-1, -1), 40, 2), 15, False),
        ("corner_bottom_right", "corner", _beside(441, 500, np.pi, (-15, 60), (-1, 0), 0.5), _p_push_dir((1, 1), 40, 2), 15, False),
        ("agent_into_wall", "wall", [60.0, 440.0, 300.0, 200.0, 0.0], _p_fixed((0, 512)), 10, False),  # never a contact
        ("corner_top_right_rot", "corner", _beside(470, 40, 0.6, (-15, 90), (-1, 0), 0.5), _p_push_cog(40, 3), 15, False),
    ]
    # Near the goal pose (256, 256, pi/4): coverage around the 0.95 success threshold.
    specs += [
        ("goal_nudge", "goal", _beside(256, 256, np.pi / 4, (0, 120), (0, 1), 1.0), _p_nudge(None, 1.5), 15, False),
        ("goal_bar_rotate", "goal", _beside(256, 256, np.pi / 4 + 0.08, (-55, 0), (0, -1), 1.0), _p_nudge((-55, 0), 4.0), 15, False),
        ("goal_side_push", "goal", _beside(259, 259, np.pi / 4, (60, 15), (1, 0), 0.5), _p_nudge(None, 3.0), 15, False),
    ]
    # Random targets, from states with the agent at the block.
    starts = [_beside(256, 220, z, (0, 120), (0, 1), 0.5), _beside(200, 260, 1.0, (60, 15), (1, 0), 0.5),
              _beside(300, 230, -1.2, (15, 70), (1, 0), -2.0), _beside(256, 256, 2.2, (0, 0), (0, -1), 0.5),
              _beside(150, 350, -2.6, (-15, 100), (-1, 0), 0.5), _beside(330, 150, 0.3, (40, 30), (0, 1), 0.5),
              _beside(256, 40, 0.0, (0, 120), (0, 1), 0.0), _beside(90, 400, 1.6, (-60, 15), (-1, 0), 0.5)]
    for i, st in enumerate(starts):
        specs.append((f"random_walk{i}", "random", st, _p_random_walk(20.0, 12.0), 20, False))
    for i, st in enumerate(starts[:4]):
        specs.append((f"uniform{i}", "random", st, _p_uniform(), 10, False))
    # Long episodes.
    specs += [
        ("long_mixed_dp0", "long", [float(v) for v in dp_reset_state(0)], _p_mixed_long(), 100, False),
        ("long_mixed_dp100003", "long", [float(v) for v in dp_reset_state(100003)], _p_mixed_long(), 100, False),
        ("long_random_walk", "long", _beside(256, 300, 0.4, (15, 80), (1, 0), 0.5), _p_random_walk(25.0, 10.0), 100, False),
    ]
    return specs


def _env_state_record(env, coverage, reward, n_contacts, success):
    rec = _body_state(env)
    rec.update({"coverage": float(coverage), "reward": float(reward), "n_contacts": int(n_contacts),
                "n_contact_points": int(env.n_contact_points), "success": bool(success)})
    return rec


def _hand_replay(reset_state, actions):
    """env.step's inner loop written out on a fresh env: the state after every physics sub-step,
    plus, per sub-step, the number of arbiters and of contact points (diagnostics only)."""
    from gym_pusht.envs.pusht import PushTEnv
    from pymunk.vec2d import Vec2d

    env = PushTEnv(obs_type="state")
    env.reset(options={"reset_to_state": reset_state})
    n_steps = int(1 / (env.dt * env.control_hz))
    subs, arbs, points = [], [], []
    for act in actions:
        action = np.array(act, dtype=np.float32)
        for _ in range(n_steps):
            acceleration = env.k_p * (action - env.agent.position) + env.k_v * (Vec2d(0, 0) - env.agent.velocity)
            env.agent.velocity += acceleration * env.dt
            env.space.step(env.dt)
            subs.append(_body_state(env))
            found = []
            env.block.each_arbiter(lambda arb: found.append(len(arb.contact_point_set.points)))
            arbs.append(len(found))
            points.append(sum(found))
    return subs, arbs, points


def trajectory_cases():
    """Episodes of gym-pusht itself: env.reset(options={"reset_to_state": s}), then env.step with
    float32 actions; the pymunk state and gym's coverage, reward, n_contacts and success after the
    reset and after every action. A few also get a per-physics-sub-step trace from a hand-written
    copy of env.step's loop, checked here against env.step."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    from gym_pusht.envs.pusht import PushTEnv

    rng = np.random.default_rng(TRAJ_SEED)
    env = PushTEnv(obs_type="state")
    episodes, summary = [], []
    for name, kind, reset_state, target, n_actions, with_substeps in _trajectory_specs():
        _, info = env.reset(options={"reset_to_state": reset_state})
        cov = env._get_coverage()
        # reset reports no reward and forces is_success = False; reward here is step's formula.
        states = [_env_state_record(env, cov, np.clip(cov / env.success_threshold, 0.0, 1.0),
                                    info["n_contacts"], info["is_success"])]
        actions = []
        for _ in range(n_actions):
            action = np.clip(target(env, rng), 0.0, 512.0).astype(np.float32)
            _, reward, terminated, _, info = env.step(action)
            assert terminated == info["is_success"]
            actions.append([float(action[0]), float(action[1])])
            states.append(_env_state_record(env, info["coverage"], reward, info["n_contacts"], info["is_success"]))
        subs, arbs, points = _hand_replay(reset_state, actions)
        for i in range(n_actions):  # the hand loop is env.step, bit for bit
            assert subs[10 * i + 9] == {k: states[i + 1][k] for k in subs[0]}, (name, i)
            assert sum(points[10 * i:10 * i + 10]) == states[i + 1]["n_contact_points"], (name, i)
        ep = {"name": name, "kind": kind, "reset_state": [float(v) for v in reset_state],
              "actions": actions, "states": states}
        if with_substeps:
            ep["substeps"] = subs
        episodes.append(ep)
        summary.append((name, n_actions, sum(s["n_contacts"] > 0 for s in states[1:11]),
                        sum(s["n_contacts"] > 0 for s in states[1:]), max(arbs),
                        sum(s["success"] for s in states[1:])))
    return episodes, summary


def write_trajectories():
    """trajectories.json from trajectory_cases(), plus the contact summary on stdout."""
    from importlib.metadata import version

    episodes, summary = trajectory_cases()
    with open(os.path.join(OUT, "trajectories.json"), "w") as f:
        json.dump({"generator": "tests/golden/generate_pusht.py",
                   "versions": {"gym_pusht": version("gym-pusht"), "pymunk": version("pymunk"),
                                "numpy": np.__version__},
                   "episodes": episodes}, f, separators=(",", ":"))
    print("trajectories.json: episode, actions, actions with contact in the first 10 / in all,"
          " most arbiters at one sub-step, actions with success")
    for row in summary:
        print(" ", *row)
    print(f"  {len(summary)} episodes, {sum(r[2] >= 7 for r in summary)} with contact in >= 7 of the"
          f" first 10 actions, {sum(r[4] >= 2 for r in summary)} with >= 2 arbiters at once")


def _no_aslr():
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    cur = libc.personality(0xFFFFFFFF)
    if cur == -1 or libc.personality(cur | 0x0040000) == -1:  # ADDR_NO_RANDOMIZE, kept across exec
        os.write(2, b"warning: ASLR stays on; coverages may change in the last bit between runs\n")


def write_trajectories_deterministic():
    """write_trajectories() in a child process with PYTHONHASHSEED=0 and address-space
    randomisation off, in a fixed environment. gym's coverage goes through shapely/GEOS, whose intersection polygon (its
    vertices and their order) depends on heap addresses, so a coverage's last bit or two
    (|diff| <= 6e-16 seen) changes from process to process; a fixed heap layout makes
    trajectories.json byte-identical run to run."""
    import subprocess
    import sys

    env = {"PYTHONHASHSEED": "0", "PYGAME_HIDE_SUPPORT_PROMPT": "1"}  # a fixed environment too
    # run_path compiles this file afresh (a stale or fresh .pyc would change the heap layout).
    code = "import runpy; runpy.run_path('generate_pusht.py', run_name='golden')['write_trajectories']()"
    subprocess.run([sys.executable, "-B", "-c", code], cwd=HERE, env=env, preexec_fn=_no_aslr, check=True)


def render_cases():
    """gym-pusht's `pixels` observation (96 x 96, cv2.resize of its 512 x 512 pygame canvas) on
    poses set directly on the bodies, no physics step, so each pose is known exactly: the block
    angle first, then its position (the body origin is then exactly that; recorded as pymunk
    reads it back), then Space.reindex_shapes_for_body, which refreshes the world vertices
    Chipmunk caches per shape (debug_draw draws those, and they are only refreshed by a step or a
    reindex). Two more cases come after real env.step calls that leave the agent pressing on the
    block: debug_draw then also draws the arbiters' contact segments (DRAW_COLLISION_POINTS),
    recorded as the endpoints it passed to draw_segment. PNGs under render/ (RGB, lossless): the
    observation and the canvas before the resize. Returns render.json's case list."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import cv2
    import pygame
    from gym_pusht.envs import pymunk_override
    from gym_pusht.envs.pusht import PushTEnv

    rdir = os.path.join(OUT, "render")
    os.makedirs(rdir, exist_ok=True)
    env = PushTEnv(obs_type="pixels_agent_pos")
    env.reset(seed=0)
    segments = []
    draw_segment = pymunk_override.DrawOptions.draw_segment

    def recording_draw_segment(self, a, b, color):
        segments.append([float(a[0]), float(a[1]), float(b[0]), float(b[1])])
        draw_segment(self, a, b, color)

    def png(name, rgb):
        cv2.imwrite(os.path.join(rdir, name), np.ascontiguousarray(rgb[:, :, ::-1]),
                    [cv2.IMWRITE_PNG_COMPRESSION, 9])
        return name

    def record(name):
        segments.clear()
        obs = env.get_obs()["pixels"]
        contacts = list(segments)
        canvas = np.transpose(np.array(pygame.surfarray.pixels3d(env._draw())), (1, 0, 2))
        assert segments == contacts + contacts  # the same scene twice
        assert np.array_equal(cv2.resize(canvas, (96, 96)), obs)
        b = env.block
        return {"name": name, "agent": [float(v) for v in env.agent.position],
                "block": [float(b.position[0]), float(b.position[1]), float(b.angle)],
                "contacts": contacts, "obs": png(f"{name}_obs.png", obs),
                "canvas": png(f"{name}_canvas.png", canvas)}

    rng = np.random.default_rng(11)
    poses = [  # name, agent position, block origin and angle
        ("goal", (100.0, 420.0), (256.0, 256.0, np.pi / 4)),
        ("near_goal", (300.0, 380.0), (261.0, 249.5, np.pi / 4 + 0.08)),
        ("setup", (256.0, 400.0), (256.0, 300.0, 0.0)),
        ("agent_on_block", (205.0, 212.0), (200.0, 200.0, 0.7)),
        ("agent_on_stem", (330.0, 330.0), (300.0, 260.0, -0.4)),
        ("left_wall", (250.0, 60.0), (70.0, 250.0, np.pi / 2)),
        ("top_wall_off_canvas", (480.0, 480.0), (300.0, 20.0, np.pi)),
        ("corner", (12.0, 500.0), (470.0, 455.0, -2.3)),
        ("agent_off_canvas", (3.0, 256.0), (140.0, 380.0, 2.2)),
        ("half_pixel_ties", (100.5, 300.5), (250.5, 200.5, 0.0)),
    ]
    for i in range(4):
        poses.append((f"random{i}", tuple(rng.uniform(20.0, 492.0, 2)),
                      (rng.uniform(60.0, 450.0), rng.uniform(60.0, 450.0), rng.uniform(-np.pi, np.pi))))
    pymunk_override.DrawOptions.draw_segment = recording_draw_segment
    try:
        cases = []
        for name, agent, (x, y, a) in poses:
            env.agent.position = (float(agent[0]), float(agent[1]))
            env.block.angle = float(a)
            env.block.position = (float(x), float(y))
            env.space.reindex_shapes_for_body(env.agent)
            env.space.reindex_shapes_for_body(env.block)
            cases.append(record(name))
            assert not cases[-1]["contacts"]
        # Contact cases: reset, then push the agent into the block until a step ends in contact.
        for name, state, target in [("contact_bar", [256.0, 420.0, 256.0, 300.0, 0.0], (256.0, 300.0)),
                                    ("contact_stem", [420.0, 330.0, 300.0, 260.0, 1.2], (300.0, 300.0))]:
            env.reset(options={"reset_to_state": state})
            for _ in range(40):
                env.step(np.array(target, dtype=np.float32))
                segments.clear()
                env._draw()
                if segments:
                    break
            assert segments, name
            cases.append(record(name))
    finally:
        pymunk_override.DrawOptions.draw_segment = draw_segment
    return cases


def main():
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, "coverage.json"), "w") as f:
        json.dump({"generator": "tests/golden/generate_pusht.py", "cases": coverage_cases()}, f)
    streams = []
    for seed in [0, 1, 42, 4294967295]:
        rs = np.random.RandomState(seed)
        streams.append({
            "seed": seed,
            "u32": [int(v) for v in rs.randint(0, 2**32, size=8, dtype=np.uint64)],
            "random_sample": [float(v) for v in rs.random_sample(5)],
            "randint_0_7": [int(rs.randint(0, 7)) for _ in range(20)],
            "randint_100_400": [int(rs.randint(100, 400)) for _ in range(20)],
            "randn": [float(rs.randn()) for _ in range(11)],
        })
    resets = [{"seed": s, "state": dp_reset_state(s)} for s in [0, 1, 2, 3, 4, 5] + list(range(100000, 100050))]
    with open(os.path.join(OUT, "np_random.json"), "w") as f:
        json.dump({"generator": "tests/golden/generate_pusht.py", "numpy": np.__version__,
                   "streams": streams, "dp_resets": resets}, f)
    with open(os.path.join(OUT, "render.json"), "w") as f:
        json.dump({"generator": "tests/golden/generate_pusht.py", "cases": render_cases()}, f, indent=1)
    write_trajectories_deterministic()


if __name__ == "__main__":
    main()
