"""`mint eval ...` subcommands.

    mint eval mjx --checkpoint CKPT --task NAME [--task ...] --num-envs N --episodes-per-task M
                  --out DIR [--replan-every K] [--ensemble intent|temporal|action|none]
                  [--sampling greedy|top_k] [--inject [--inject-demos DEMOS_DIR]] [--seed S]
                  [--actor policy|expert|expert_sdat|replay] [--layout-jitter M] [--impl auto|jax|warp|c]

`--actor expert` / `expert_sdat` are oracles: the scripted expert plans each chunk (optionally through the
checkpoint's SDAT round trip), with the same normalisation, ensembler and controller, so they bound what the
chunking / the tokenizer allow a perfect policy to reach. `--actor replay` plays one demonstration per task
(`--inject-demos`, else one rolled out here) open loop: the one-shot baseline. `--layout-jitter M`: every episode
starts at its task's demonstration's layout, each object moved by up to +- M metres (the one-shot protocol:
LIBERO's init states vary around one scene). `--impl` picks the physics: `auto` (the default) MuJoCo C on a CPU and
MJX's JAX backend on an accelerator; `jax`; `warp`, MuJoCo Warp through MJX (needs `pip install 'mint_jax[warp]'`;
for NVIDIA GPUs); `c`, MuJoCo C called from the jitted loop (`sim/cphysics.py`; the quickstart's evaluation 5x
faster than MJX-JAX on a 2-core CPU). Evaluate in the physics the demonstrations were made in.

Writes DIR/results.json (success per task with 95% Wilson intervals, episode lengths, timing),
DIR/success.png and DIR/rollouts.gif (`eval/mjx.py`, `eval/report.py`).

    mint eval metaworld --checkpoint CKPT [--tasks mt50|mt10|NAME ...] [--episodes 50] [--replan-every 4]
                        [--seed S] [--sampling greedy] --out DIR

serves the checkpoint on localhost and runs MetaWorld in `.venv-metaworld` (`eval/metaworld.py`); writes
DIR/results.json, DIR/report.md (by the paper's difficulty groups) and DIR/success.png.

    mint eval libero --checkpoint CKPT --suite libero_spatial|libero_object|libero_goal|libero_10|libero_90
                     [--task N ...] [--trials 50] [--replan-every 4] [--seed 7] [--video N] [--max-steps N]
                     [--soft-reset] [--workers W] [--inject-demos DATASET [--inject-episode N]] --out DIR

serves the checkpoint on localhost and runs the real LIBERO simulation in `.venv-libero` (`eval/libero.py`,
`eval/clients/libero_client.py`: openpi's protocol); writes DIR/results.json (success per task and for the
suite, 95% Wilson intervals), DIR/success.png and DIR/videos/. `--inject-demos` (one-shot intent injection):
each task's planned chunks keep the intent token of one demonstration of its instruction from DATASET.
"""

from __future__ import annotations

from mint_jax.errors import MintError
from mint_jax.policy import ensemble as ens


def cmd_mjx(args) -> int:
    from mint_jax.errors import ConfigError
    from mint_jax.eval.mjx import EvalConfig, Evaluator
    from mint_jax.eval.report import write_all
    from mint_jax.policy.api import Policy
    from mint_jax.policy.decode import SamplingConfig
    from mint_jax.sim import tasks

    if args.inject_demos and not (args.inject or args.actor == "replay" or args.layout_jitter):
        raise ConfigError("--inject-demos needs --inject, --actor replay or --layout-jitter")
    policy = Policy.load(args.checkpoint)
    cfg = EvalConfig(
        tasks=tuple(args.task or tasks.DEFAULT_SUITE),
        num_envs=args.num_envs,
        episodes_per_task=args.episodes_per_task,
        replan_every=args.replan_every,
        ensemble=args.ensemble,
        ensemble_set=tuple(args.ensemble_set or ()),
        sampling=SamplingConfig(method=args.sampling),
        inject=args.inject,
        seed=args.seed,
        actor=args.actor,
        impl=args.impl,
        layout_jitter=args.layout_jitter,
    )
    demos = None
    if args.inject_demos:
        from mint_jax.sim.demos import read_demos

        demos = read_demos(args.inject_demos, cfg.tasks)
    ev = Evaluator(policy, cfg, demos=demos)
    res = ev.run(progress=not args.no_progress)
    paths = write_all(res, ev.env, args.out)
    for name, t in res["tasks"].items():
        print(
            f"  {name:18s} {100 * t['success_rate']:5.1f}%  ({t['successes']}/{t['episodes']}, 95% CI "
            f"{100 * t['ci95'][0]:.0f}-{100 * t['ci95'][1]:.0f}%)"
        )
    print(f"mint: average success {100 * res['average_success']:.1f}% -> {paths['results']}")
    return 0


def cmd_metaworld(args) -> int:
    from mint_jax.errors import ConfigError
    from mint_jax.eval import metaworld, remote
    from mint_jax.policy.api import Policy, PolicyCheckpointError
    from mint_jax.policy.decode import SamplingConfig
    from mint_jax.tokenizer.checkpoint import resolve_checkpoint_dir

    tasks = metaworld.resolve_tasks(args.tasks)
    if args.episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {args.episodes}")
    remote.env_python("metaworld")  # the environment exists, before the checkpoint is loaded
    try:
        resolve_checkpoint_dir(args.checkpoint)
    except (OSError, MintError) as e:
        raise ConfigError(f"checkpoint {args.checkpoint}: {e}") from None
    try:
        policy = Policy.load(args.checkpoint, sampling=SamplingConfig(method=args.sampling), seed=args.seed)
    except PolicyCheckpointError as e:
        raise ConfigError(str(e)) from None
    metaworld.check_policy(policy)
    res = metaworld.evaluate(
        policy,
        tasks,
        episodes=args.episodes,
        replan_every=args.replan_every,
        seed=args.seed,
        out=args.out,
        ensemble=args.ensemble,
        progress=not args.no_progress,
        max_steps=args.max_steps,
    )
    for g, row in res["groups"].items():
        lo, hi = row["ci95"]
        print(
            f"  {metaworld.GROUP_NAMES[g]:10s} {100 * row['average_success']:5.1f}%  ({row['successes']}/"
            f"{row['episodes']}, 95% CI {100 * lo:.0f}-{100 * hi:.0f}%)"
        )
    print(
        f"mint: MetaWorld average over groups {100 * res['average_over_groups']:.1f}% (over tasks "
        f"{100 * res['average_over_tasks']:.1f}%) -> {args.out}/results.json"
    )
    return 0


def register_metaworld(sub) -> None:
    p = sub.add_parser("metaworld", help="closed-loop MetaWorld evaluation through the policy server")
    p.add_argument("--checkpoint", required=True, help="policy checkpoint dir or training workdir")
    p.add_argument("--tasks", nargs="+", default=None, help="mt50 (default) | mt10 | task names")
    p.add_argument("--episodes", type=int, default=50, help="episodes per task")
    p.add_argument("--replan-every", type=int, default=4, help="actions executed per chunk")
    p.add_argument("--ensemble", default="intent", choices=ens.MODES)
    p.add_argument("--sampling", default="greedy", help="greedy | top_k | top_p | temperature")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=None, help="cap episodes at N steps (default: MetaWorld's 500)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_metaworld)


def register(sub) -> None:
    p = sub.add_parser("mjx", help="batched closed-loop evaluation of a policy checkpoint in MJX")
    p.add_argument("--checkpoint", required=True, help="policy checkpoint dir or training workdir")
    p.add_argument("--task", action="append", help="task name (repeat; default: the default suite)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--episodes-per-task", type=int, default=50)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--replan-every", type=int, default=1, help="episode steps between new chunks")
    p.add_argument("--ensemble", default="intent", choices=ens.MODES)
    p.add_argument(
        "--ensemble-set",
        action="append",
        metavar="KEY=VALUE",
        help="change a field of the ensembler (repeat; policy/ensemble.py: EnsembleConfig), e.g. age_decay=0.1",
    )
    p.add_argument("--sampling", default="greedy", help="greedy | top_k | top_p | temperature")
    p.add_argument(
        "--inject",
        action="store_true",
        help="one-shot intent injection: force the s1 tokens of one expert demo per task",
    )
    p.add_argument(
        "--inject-demos",
        default=None,
        help="a `mint sim demos` dataset whose first episode per task is injected (or replayed, "
        "`--actor replay`; default: one expert episode rolled out here)",
    )
    p.add_argument(
        "--actor",
        default="policy",
        choices=("policy", "expert", "expert_sdat", "replay"),
        help="who plans the chunks: the policy, an oracle (the scripted expert, raw or through "
        "the checkpoint's SDAT round trip), or replay (one demonstration per task, open loop)",
    )
    p.add_argument(
        "--layout-jitter",
        type=float,
        default=0.0,
        help="metres: every episode starts at its task's demonstration's layout (`--inject-demos`, else one rolled "
        "out here), each object moved by up to +- this (default 0: layouts anywhere in the task's range)",
    )
    p.add_argument(
        "--impl",
        default="auto",
        choices=("auto", "jax", "warp", "c"),
        help="physics: auto (MuJoCo C on a CPU, MJX-JAX on an accelerator), jax (MJX), warp (MuJoCo Warp through "
        "MJX; needs warp-lang, for NVIDIA GPUs) or c (MuJoCo C from the jitted loop)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_mjx)
    register_metaworld(sub)
    register_libero(sub)


def cmd_libero(args) -> int:
    from mint_jax.eval import libero, remote
    from mint_jax.policy.api import Policy, load_policy
    from mint_jax.policy.decode import SamplingConfig

    cfg = libero.LiberoConfig(
        suite=args.suite,
        tasks=tuple(args.task) if args.task else None,
        trials=args.trials,
        replan_every=args.replan_every,
        seed=args.seed,
        video=args.video,
        max_steps=args.max_steps,
        ensemble=args.ensemble,
        soft_reset=args.soft_reset,
        workers=args.workers,
        inject_demos=args.inject_demos,
        inject_episode=args.inject_episode,
    )
    remote.env_python("libero")  # the environment exists, before the checkpoint is loaded
    params, tok, pcfg, scfg, assets = load_policy(args.checkpoint)
    sampling = SamplingConfig(method=args.sampling)
    policy = Policy(params, tok, pcfg, scfg, norm_stats=assets.get("norm_stats"), sampling=sampling, seed=args.seed)
    libero.check_policy(policy)
    source = assets.get("source")
    res = libero.evaluate(
        policy, cfg, args.out, progress=not args.no_progress, checkpoint=args.checkpoint, source=source
    )
    for name, t in res["tasks"].items():
        lo, hi = t["ci95"]
        print(
            f"  {t['task_id']:2d} {100 * t['success_rate']:5.1f}%  ({t['successes']}/{t['episodes']}, 95% CI "
            f"{100 * lo:.0f}-{100 * hi:.0f}%)  {t.get('instruction', name)}"
        )
    row = res["groups"][cfg.suite]
    lo, hi = row["ci95"]
    print(
        f"mint: {cfg.suite} success {100 * row['success_rate']:.1f}% ({row['successes']}/{row['episodes']}, "
        f"95% CI {100 * lo:.0f}-{100 * hi:.0f}%) -> {args.out}/results.json"
    )
    return 0


def register_libero(sub) -> None:
    p = sub.add_parser("libero", help="closed-loop LIBERO evaluation through the policy server")
    p.add_argument("--checkpoint", required=True, help="policy checkpoint dir or training workdir")
    p.add_argument(
        "--suite", required=True, help="libero_spatial | libero_object | libero_goal | libero_10 | libero_90"
    )
    p.add_argument("--task", type=int, nargs="+", default=None, help="task indices (default: the whole suite)")
    p.add_argument("--trials", type=int, default=50, help="trials per task (its init states 0..N-1; at most 50)")
    p.add_argument("--replan-every", type=int, default=4, help="actions executed per chunk (MINT: 4, openpi: 5)")
    p.add_argument("--ensemble", default="intent", choices=ens.MODES)
    p.add_argument("--sampling", default="greedy", help="greedy | top_k | top_p | temperature")
    p.add_argument("--seed", type=int, default=7, help="env.seed and the server's sampling seed (openpi: 7)")
    p.add_argument("--video", type=int, default=0, metavar="N", help="videos of the first N episodes")
    p.add_argument("--max-steps", type=int, default=None, help="policy steps per episode (default: the suite's)")
    p.add_argument(
        "--soft-reset",
        action="store_true",
        help="env.reset() without re-loading the model (robosuite's hard reset, the default, re-loads it: "
        "~13 s per episode on a CPU)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="simulator clients at once against the one server (tasks, or a task's trials, split between them; "
        "each renders on its own: use about one per core or GPU share)",
    )
    p.add_argument(
        "--inject-demos",
        default=None,
        metavar="DATASET",
        help="one-shot intent injection: a LIBERO dataset (RLDS folder or hf://datasets/...) holding a demonstration "
        "of each evaluated task; its s1 tokens are forced at every plan (the paper's MINT-Zero transfer)",
    )
    p.add_argument(
        "--inject-episode", type=int, default=0, metavar="N", help="which demonstration of each instruction (from 0)"
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_libero)
