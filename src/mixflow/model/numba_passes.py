"""numba passes of the compiled kernel (:mod:`mixflow.model.pipeline` sets them up): one that forwards copies.

Why: numba inlines an ``inline="always"`` function by binding each parameter to the caller's
argument with a copy, ``param = arg``, and it lowers a copy of a tuple of arrays by taking a
reference to *every* array in it (an atomic ``NRT_incref`` each, and an ``NRT_decref`` each when
the copy dies). The kernel passed the spec ``S`` (then about 80 arrays) and the work namedtuples to
every stage of every step, so that was hundreds of atomic reference operations per step unless
LLVM's reference pruner removes them, which it does only where incref and decref sit in simple
patterns: in the staged kernel about 160 increfs and 160 decrefs per step survived, more than
half of the compiled time (measured with ``perf``; the old single-function kernel had none).

The pass below rewrites, after typing, every copy ``a = b`` of an array or tuple whose target and
source are each assigned exactly once into a use of ``b`` itself. That is exact: ``b`` is never
reassigned, and every use of ``a`` comes after ``a = b``, so it reads the same value (phi nodes are
stripped before the pass, so a loop-carried variable has several assignments and is left alone).
"""

from __future__ import annotations

from numba.core import ir, types
from numba.core.compiler import CompilerBase, DefaultPassBuilder
from numba.core.compiler_machinery import FunctionPass, register_pass
from numba.core.ir_utils import build_definitions, replace_var_names
from numba.core.typed_passes import InlineOverloads

__all__ = ["KernelCompiler", "NoAliasKernelCompiler"]


@register_pass(mutates_CFG=False, analysis_only=False)
class ForwardCopies(FunctionPass):
    """Replace each single-assignment copy ``a = b`` of an array or tuple by ``b``."""

    _name = "mixflow_forward_copies"

    def __init__(self):
        FunctionPass.__init__(self)

    def run_pass(self, state):
        blocks = state.func_ir.blocks
        n_assigned: dict[str, int] = {}
        for block in blocks.values():
            for st in block.find_insts(ir.Assign):
                n_assigned[st.target.name] = n_assigned.get(st.target.name, 0) + 1
        alias = {}
        for block in blocks.values():
            for st in block.find_insts(ir.Assign):
                a, b = st.target.name, st.value
                if (
                    isinstance(b, ir.Var)
                    and isinstance(state.typemap.get(a), (types.Array, types.BaseTuple))
                    and n_assigned[a] == 1
                    and n_assigned.get(b.name) == 1
                ):
                    alias[a] = b.name
        if not alias:
            return False

        def source(name):
            while name in alias:
                name = alias[name]
            return name

        alias = {a: source(a) for a in alias}
        for block in blocks.values():
            block.body = [st for st in block.body if not (isinstance(st, ir.Assign) and st.target.name in alias)]
        replace_var_names(blocks, alias)
        state.func_ir._definitions = build_definitions(blocks)
        return True


@register_pass(mutates_CFG=False, analysis_only=False)
class NoAliasArguments(FunctionPass):
    """Mark the function's pointer arguments (its arrays' data among them) ``noalias`` for LLVM: the caller
    promises that no two of its arrays overlap, so that the compiler may keep values in registers across
    stores and turn loops over neighbouring elements into SIMD instructions. numba has the flag, but no
    decorator option sets it."""

    _name = "mixflow_noalias_arguments"

    def __init__(self):
        FunctionPass.__init__(self)

    def run_pass(self, state):
        state.flags.noalias = True
        return False


class KernelCompiler(CompilerBase):
    """numba's nopython pipeline with :class:`ForwardCopies` after typing (``pipeline_class=``)."""

    extra_passes: tuple = ()  # passes run after ForwardCopies, in order

    def define_pipelines(self):
        pm = DefaultPassBuilder.define_nopython_pipeline(self.state)
        pm.add_pass_after(ForwardCopies, InlineOverloads)
        after = ForwardCopies
        for p in self.extra_passes:
            pm.add_pass_after(p, after)
            after = p
        pm.finalize()
        return [pm]


class NoAliasKernelCompiler(KernelCompiler):
    """:class:`KernelCompiler` for a function whose array arguments never overlap (:class:`NoAliasArguments`)."""

    extra_passes = (NoAliasArguments,)
