"""`mint eval ...` subcommands.

    mint eval mjx --checkpoint CKPT --task NAME [--task ...] --num-envs N --episodes-per-task M
                  --out DIR [--replan-every K] [--ensemble intent|temporal|none]
                  [--sampling greedy|top_k] [--inject [--inject-demos DEMOS_DIR]] [--seed S]
                  [--actor policy|expert|expert_sdat] [--impl jax|warp]

`--actor expert` / `expert_sdat` are oracles: the scripted expert plans each chunk (optionally through
the checkpoint's SDAT round trip), with the same normalisation, ensembler and controller, so they bound
what the chunking / the tokenizer allow a perfect policy to reach. `--impl warp` steps the physics with
MuJoCo Warp through MJX (needs `pip install 'mint_jax[warp]'`; for NVIDIA GPUs).

Writes DIR/results.json (success per task with 95% Wilson intervals, episode lengths, timing),
DIR/success.png and DIR/rollouts.gif (`eval/mjx.py`, `eval/report.py`).
"""

from __future__ import annotations


def cmd_mjx(args) -> int:
    from mint_jax.errors import ConfigError
    from mint_jax.eval.mjx import EvalConfig, Evaluator
    from mint_jax.eval.report import write_all
    from mint_jax.policy.api import Policy
    from mint_jax.policy.decode import SamplingConfig
    from mint_jax.sim import tasks

    if args.inject_demos and not args.inject:
        raise ConfigError("--inject-demos needs --inject")
    policy = Policy.load(args.checkpoint)
    cfg = EvalConfig(
        tasks=tuple(args.task or tasks.DEFAULT_SUITE),
        num_envs=args.num_envs,
        episodes_per_task=args.episodes_per_task,
        replan_every=args.replan_every,
        ensemble=args.ensemble,
        sampling=SamplingConfig(method=args.sampling),
        inject=args.inject,
        seed=args.seed,
        actor=args.actor,
        impl=args.impl,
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


def register(sub) -> None:
    p = sub.add_parser("mjx", help="batched closed-loop evaluation of a policy checkpoint in MJX")
    p.add_argument("--checkpoint", required=True, help="policy checkpoint dir or training workdir")
    p.add_argument("--task", action="append", help="task name (repeat; default: the default suite)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--episodes-per-task", type=int, default=50)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--replan-every", type=int, default=1, help="episode steps between new chunks")
    p.add_argument("--ensemble", default="intent", choices=("intent", "temporal", "none"))
    p.add_argument("--sampling", default="greedy", help="greedy | top_k | top_p | temperature")
    p.add_argument(
        "--inject",
        action="store_true",
        help="one-shot intent injection: force the s1 tokens of one expert demo per task",
    )
    p.add_argument(
        "--inject-demos",
        default=None,
        help="a `mint sim demos` dataset whose first episode per task is injected "
        "(default: one expert episode rolled out here)",
    )
    p.add_argument(
        "--actor",
        default="policy",
        choices=("policy", "expert", "expert_sdat"),
        help="who plans the chunks: the policy, or an oracle (the scripted expert, raw or through "
        "the checkpoint's SDAT round trip)",
    )
    p.add_argument(
        "--impl",
        default="jax",
        choices=("jax", "warp"),
        help="MJX physics backend: jax, or warp (MuJoCo Warp kernels; needs warp-lang, for NVIDIA GPUs)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_mjx)
