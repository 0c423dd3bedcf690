"""C code generation and compilation: compiled = symbolic, cache, determinism, clear failures."""

import re

import casadi as ca
import numpy as np
import pytest

from toolkit.codegen import (DEFAULT_OPT_FLAGS, compile_functions, compile_shared, generate_c,
                             load_functions)
from toolkit.errors import CodegenError
from toolkit.models.cart_pole.plant import cart_pole_plant


@pytest.fixture(scope="module")
def compiled():
    plant = cart_pole_plant()
    return plant, compile_functions(list(plant.functions().values()), plant.name)


def random_args(fn, rng):
    """Random numeric arguments with ``fn``'s input shapes (t, x, u, p, seeds)."""
    return [rng.uniform(-2, 2, (fn.size1_in(i), fn.size2_in(i))) for i in range(fn.n_in())]


def test_compiled_C_equals_symbolic_for_every_function(compiled):
    assert_compiled_equals_symbolic(*compiled)


def assert_compiled_equals_symbolic(plant, lib):
    """Every function of ``plant`` compiled in ``lib`` gives its symbolic values to 1e-12."""
    rng = np.random.default_rng(7)
    for kind, symbolic in plant.functions().items():
        c_fn = lib[symbolic.name()]
        for _ in range(5):
            args = random_args(symbolic, rng)
            args[3] = plant.p * rng.uniform(0.5, 1.5, plant.p.size)  # keep the masses positive
            want = symbolic(*args)
            got = c_fn(*args)
            want, got = (want,) if symbolic.n_out() == 1 else want, \
                (got,) if symbolic.n_out() == 1 else got
            for w, g in zip(want, got):
                w, g = np.array(w), np.array(g)
                assert w.shape == g.shape and np.all(np.isfinite(w))
                assert np.max(np.abs(w - g), initial=0.0) <= 1e-12 * max(1.0, np.abs(w).max())


def test_second_build_is_a_cache_hit(compiled):
    plant, first = compiled
    again = compile_shared([first.code.c_file], plant.name)
    assert again.cache_hit
    assert again.path == first.library.path and again.digest == first.library.digest
    assert again.flags[: len(DEFAULT_OPT_FLAGS)] == DEFAULT_OPT_FLAGS
    assert again.compiler_identity  # e.g. "cc (Debian 12.2.0-14) 12.2.0"


def test_other_flags_are_another_cache_entry(tmp_path):
    fn = cart_pole_plant().ode
    code = generate_c([fn], "flags_probe", tmp_path)
    o1 = compile_shared([code.c_file], "flags_probe", opt_flags=("-O1",), cache_dir=tmp_path)
    o0 = compile_shared([code.c_file], "flags_probe", opt_flags=("-O0",), cache_dir=tmp_path)
    assert not o1.cache_hit and not o0.cache_hit and o0.path != o1.path
    assert compile_shared([code.c_file], "flags_probe", opt_flags=("-O0",),
                          cache_dir=tmp_path).cache_hit
    x = np.linspace(0.1, 0.7, 4)
    p = cart_pole_plant().p
    ext0, ext1 = (load_functions(lib, [fn.name()])[fn.name()] for lib in (o0, o1))
    np.testing.assert_allclose(np.array(ext0(0, x, [0.5, 0.2], p)),
                               np.array(ext1(0, x, [0.5, 0.2], p)), rtol=0, atol=1e-14)


def test_generated_C_is_byte_identical_across_generations(tmp_path):
    files = []
    for run in ("a", "b"):
        plant = cart_pole_plant()  # fresh symbols each time
        code = generate_c(list(plant.functions().values()), plant.name, tmp_path / run)
        files.append((code.c_file.read_bytes(), code.h_file.read_bytes(), code.digest))
    assert files[0] == files[1]
    assert b"CartPole_ode_adj" in files[0][0]


def test_unchanged_file_is_not_rewritten(tmp_path):
    fn = cart_pole_plant().out
    code = generate_c([fn], "stable", tmp_path)
    before = code.c_file.stat().st_mtime_ns
    generate_c([fn], "stable", tmp_path)
    assert code.c_file.stat().st_mtime_ns == before


def test_compile_failure_shows_compiler_message_and_file(tmp_path):
    src = tmp_path / "broken.c"
    src.write_text("int f(void) { return undeclared_variable; }\n")
    with pytest.raises(CodegenError) as err:
        compile_shared([src], "broken", cache_dir=tmp_path / "cache")
    msg = str(err.value)
    assert re.search(rf"compiling {re.escape(str(src))} failed \(exit \d+\)", msg)
    assert "broken.c:1" in msg and "undeclared_variable" in msg and "error" in msg
    assert not list((tmp_path / "cache").rglob("*.so"))  # no half-built library is cached


def test_missing_compiler_says_what_to_install(tmp_path, monkeypatch):
    src = tmp_path / "ok.c"
    src.write_text("int f(void) { return 1; }\n")
    monkeypatch.setenv("CC", "/nonexistent")
    with pytest.raises(CodegenError, match=re.escape(
            "C compiler '/nonexistent' not found (from CC='/nonexistent'): install one "
            "(Debian/Ubuntu: apt-get install gcc) or set CC to a working compiler")):
        compile_shared([src], "ok", cache_dir=tmp_path)
    with pytest.raises(CodegenError, match=r"C compiler 'no-such-cc' not found: install one"):
        compile_shared([src], "ok", cc="no-such-cc", cache_dir=tmp_path)


def test_missing_source_is_named(tmp_path):
    with pytest.raises(CodegenError, match=re.escape(f"C source {tmp_path / 'gone.c'} does not "
                                                     "exist")):
        compile_shared([tmp_path / "gone.c"], "gone")


def test_function_with_free_symbols_is_refused(tmp_path):
    x, k = ca.SX.sym("x"), ca.SX.sym("k")
    leaky = ca.Function("leaky", [x], [k * x], {"allow_free": True})
    with pytest.raises(CodegenError, match=r"function 'leaky' has free symbols k: every "
                                           r"symbol must be an input"):
        generate_c([leaky], "leaky", tmp_path)
    assert not list(tmp_path.iterdir())


def test_bad_function_lists_are_refused(tmp_path):
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [2 * x])
    with pytest.raises(CodegenError, match=r"generate_c\('twice'\): duplicate function names "
                                           r"\['f'\]"):
        generate_c([f, f], "twice", tmp_path)
    with pytest.raises(CodegenError, match=r"generate_c\('none'\): no functions given"):
        generate_c([], "none", tmp_path)


def test_unknown_function_in_library_is_named(compiled):
    plant, lib = compiled
    with pytest.raises(CodegenError, match=rf"compiled library lib{plant.name}\.so has no "
                                           rf"function 'ode'; it has {plant.name}_ode, "):
        lib["ode"]
    with pytest.raises(CodegenError, match=r"cannot load function 'nope' from .*\.so"):
        load_functions(lib.library, ["nope"])


# ------------------------------------------------------------------- status of slow builds
def _tiny(name: str) -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [ca.sin(x) * 2])


def test_slow_builds_say_what_they_do_and_how_long_it_took(tmp_path, monkeypatch, capsys):
    """With a threshold of 0 every step counts as slow: generation and compilation report."""
    import toolkit.progress as progress

    monkeypatch.setattr(progress, "STATUS_AFTER", 0.0)
    compile_functions([_tiny("status_tiny")], "status_tiny", out_dir=tmp_path)
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 4, lines
    assert re.fullmatch(r"toolkit: generating C for status_tiny \(1 function, \d+ instructions\) "
                        r"\.\.\.", lines[0])
    assert re.fullmatch(r"toolkit: generating C for status_tiny \(.*\): done in \d+\.\d s",
                        lines[1])
    assert re.fullmatch(r"toolkit: compiling libstatus_tiny.so \(1 C file, \d+\.\d MB, \S+ -O1\) "
                        r"\.\.\.", lines[2])
    assert re.fullmatch(r"toolkit: compiling libstatus_tiny.so \(.*\): done in \d+\.\d s",
                        lines[3])


def test_quick_and_cached_builds_stay_silent(tmp_path, capsys):
    compile_functions([_tiny("quiet_tiny")], "quiet_tiny", out_dir=tmp_path)
    capsys.readouterr()
    compile_functions([_tiny("quiet_tiny")], "quiet_tiny", out_dir=tmp_path)  # a cache hit
    assert capsys.readouterr().err == ""


def test_a_step_still_running_after_the_threshold_reports_while_it_runs():
    import io
    import time

    from toolkit.progress import BuildStatus

    stream = io.StringIO()
    with BuildStatus("compiling libbig.so", after=0.05, stream=stream):
        deadline = time.monotonic() + 5.0
        while not stream.getvalue() and time.monotonic() < deadline:
            time.sleep(0.01)
        during = stream.getvalue()
    assert during == "toolkit: compiling libbig.so ...\n"
    assert re.fullmatch(r"toolkit: compiling libbig.so: done in \d+\.\d s\n",
                        stream.getvalue()[len(during):])
    failed = io.StringIO()
    with pytest.raises(CodegenError), BuildStatus("compiling libbad.so", after=0.0,
                                                  stream=failed):
        raise CodegenError("compiler error")
    assert failed.getvalue().splitlines()[-1].startswith("toolkit: compiling libbad.so: failed "
                                                         "after ")
