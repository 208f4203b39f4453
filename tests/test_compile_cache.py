"""`compile_cache.use`: programs compiled inside are written to folder/<cpu fingerprint> and loaded from it by a
later compile of the same program; the process's cache setting comes back afterwards; the fingerprint follows the
CPU's model and flags."""

import jax
import jax.numpy as jnp

from mint_jax import compile_cache


def _program(x):
    for i in range(3):
        x = jnp.tanh(x @ x.T + i)
    return x


def test_programs_are_written_then_loaded(tmp_path):
    hits = []
    jax.monitoring.register_event_listener(lambda event, **kw: hits.append(event))
    before = jax.config.jax_compilation_cache_dir
    x = jnp.ones((8, 8))
    with compile_cache.use(tmp_path, min_seconds=0.0) as folder:
        assert folder.parent == tmp_path and folder.name == compile_cache.cpu_fingerprint()
        jax.jit(_program)(x).block_until_ready()
        written = sorted(p.name for p in folder.iterdir())
        assert len(written) == 1 and written[0].startswith("jit__program")
        jax.clear_caches()  # the in-memory caches: the next compile must come from the folder
        n = sum(e == "/jax/compilation_cache/cache_hits" for e in hits)
        jax.jit(_program)(x).block_until_ready()
        assert sum(e == "/jax/compilation_cache/cache_hits" for e in hits) == n + 1
        assert sorted(p.name for p in folder.iterdir()) == written
    assert jax.config.jax_compilation_cache_dir == before


def test_fingerprint_follows_the_cpu():
    zen5 = "processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse avx512f\n"
    zen1 = zen5.replace(" avx512f", "")
    a, b = compile_cache.cpu_fingerprint(zen5), compile_cache.cpu_fingerprint(zen1)
    assert a != b and len(a) == 12 and int(a, 16) >= 0
    # the processor's number and other fields (its clock, which varies) do not change it
    assert compile_cache.cpu_fingerprint(zen5.replace(": 0", ": 1") + "cpu MHz\t\t: 2600.0\n") == a
