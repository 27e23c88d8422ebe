"""Fields that can be freed: what an object allocates while it is built, held in Taichi SNode trees of its own.

Taichi places every ``ti.field`` on its root and, at the next kernel launch, finalises the pending ones into an SNode
tree that it keeps for the life of the program: a solver built again (a rank whose zone outgrew its slots or its grid,
taichi_mps/parallel/rank.py) would hold the old solver's memory until the run ends.  ``allocate(build)`` runs
``build()`` with the root's finalisation captured, so that every tree made while it runs (the fields ``build`` placed,
whatever kernels it launched) is returned to the caller, and ``free(trees)`` destroys them (Taichi then recompiles
every kernel on its next launch).  It reaches into Taichi 1.7's root-finalisation (``PyTaichi.materialize_root_fb``);
where that is not there it builds as usual and returns no trees (the memory then stays allocated).

Captures nest: a tree made inside an inner ``allocate`` (a preconditioner that places its slots apart, built
inside a rank's solver) belongs to the outer one's trees as well, so freeing the outer frees it too.
"""
from taichi.lang import impl

_OPEN = []      # the tree lists of the captures under way, outermost first


def allocate(build):
    """(``build()``, the SNode trees of the fields it placed)."""
    try:
        from taichi._snode.fields_builder import FieldsBuilder
        rt = impl.get_runtime()
        cls = type(rt)
        orig = cls.__dict__["materialize_root_fb"]
    except (ImportError, KeyError, AttributeError):
        return build(), []
    rt.materialize_root_fb(False)            # fields pending before the build: a tree that is not ours
    trees = []

    def finalize(is_first_call=False):        # PyTaichi.materialize_root_fb, keeping the tree it makes
        if impl.root.finalized or (impl.root.empty and not is_first_call):
            return
        if rt.prog.config().debug:
            impl.root._allocate_adjoint_checkbit()
        tree = impl.root.finalize(raise_warning=False)
        for held in _OPEN:
            held.append(tree)
        impl._root_fb = FieldsBuilder()

    outermost = not _OPEN
    _OPEN.append(trees)
    if outermost:
        cls.materialize_root_fb = staticmethod(finalize)
    try:
        out = build()
        finalize()
    finally:
        _OPEN.pop()
        if outermost:
            cls.materialize_root_fb = orig
    return out, trees


def free(trees):
    """Destroy the trees ``allocate`` returned (their fields must not be used again)."""
    for t in trees:
        if not t.destroyed:
            t.destroy()
