"""Write the API reference pages (``docs/api/*.rst``) from the public modules' ``__all__``.

Each public object is documented once, in the module that defines it, or in the package that
exports it when the package's ``__all__`` is its public interface (``ntgpy.distributed``,
``ntgpy.solvers``, ``ntgpy.theory``, ``ntgpy.codegen``); the package's own modules get their
docstring only. References through a re-export (``ntgpy.FlatSystem`` for
``ntgpy.flat.FlatSystem``, ``ntgpy.distributed.agents.Agent`` for ``ntgpy.distributed.Agent``)
are resolved to that one description by :func:`resolve_reexport`.

autosummary's stub generation cannot express "package members here, module docstrings there",
hence these few lines; the pages themselves are ordinary autodoc directives.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import pkgutil
import re
from pathlib import Path

from docutils import nodes

# (section title, modules), in the order of the layers of DEVELOPERS.md. A module that does
# not exist (yet) is left out, so the site builds on a tree with or without it.
SECTIONS = [
    ("Layer 1: splines and quadrature", ["ntgpy.bspline", "ntgpy.quadrature"]),
    ("Layer 2: flat systems, generated code, trajectories",
     ["ntgpy.flat", "ntgpy.coupled", "ntgpy.codegen", "ntgpy.trajectory"]),
    ("Layer 3: optimal control problems", ["ntgpy.ocp", "ntgpy.location_functions", "ntgpy.nlp",
                                           "ntgpy.transcription_cache"]),
    ("Layer 4: solvers", ["ntgpy.solvers"]),
    ("Layer 5: closed loops and receding horizon control",
     ["ntgpy.results", "ntgpy.integration", "ntgpy.closed_loop", "ntgpy.rhc"]),
    ("Layer 6: distributed receding horizon control", ["ntgpy.distributed"]),
    ("Theory (linear data, Sections II-IV)", ["ntgpy.theory"]),
    ("Plots, exports and adapters", ["ntgpy.plot", "ntgpy.interop", "ntgpy.interop.casadi",
                                     "ntgpy.interop.control"]),
    ("Models", ["ntgpy.models.walking_robot", "ntgpy.models.walking_robot_linear",
                "ntgpy.models.oscillator_chain", "ntgpy.models.chain_plant",
                "ntgpy.models.chain_linear",
                "ntgpy.models.chain_systems", "ntgpy.models.chain_maps",
                "ntgpy.models.chain_rhc"]),
]
PACKAGES = {"ntgpy.codegen", "ntgpy.distributed", "ntgpy.solvers", "ntgpy.theory"}


def _exists(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def _title(text: str, char: str) -> str:
    return f"{text}\n{char * len(text)}\n"


def _reexported(name: str, described: set[str]) -> list[str]:
    """Names in ``name.__all__`` defined in another described module (described there)."""
    module = importlib.import_module(name)
    out = []
    for attr in getattr(module, "__all__", ()):
        obj = getattr(module, attr, None)
        if not (inspect.isclass(obj) or inspect.isroutine(obj)):
            continue                      # data: its home cannot be told from the value
        home = obj.__module__
        if home != name and any(home == d or (d in PACKAGES and home.startswith(d + "."))
                                for d in described):
            out.append(attr)
    return out


def module_page(name: str, described: set[str]) -> str:
    """The rst page of one public module (or package, with its modules' other names)."""
    lines = [_title(f"``{name}``", "="), f".. automodule:: {name}", "   :members:",
             "   :show-inheritance:"]
    again = [] if name in PACKAGES else _reexported(name, described)
    if again:
        lines += [f"   :exclude-members: {', '.join(again)}", "",
                  "Also exported here, and described where they are defined: "
                  + ", ".join(f":py:obj:`{name}.{a}`" for a in again) + "."]
    lines.append("")
    if name in PACKAGES:
        package = importlib.import_module(name)
        subs = sorted(m.name for m in pkgutil.iter_modules(package.__path__))
        lines += [_title("Modules", "-"),
                  f"The names above are the package's interface (``{name}.__all__``); its "
                  "modules follow, with their other public names.", ""]
        exported = ", ".join(package.__all__)
        for sub in subs:
            lines += [_title(f"``{name}.{sub}``", "~"), f".. automodule:: {name}.{sub}",
                      "   :members:", f"   :exclude-members: {exported}", ""]
    return "\n".join(lines)


def index_page(sections: list[tuple[str, list[str]]]) -> str:
    """``api/index.rst``: the top-level names, then one toctree per layer."""
    import ntgpy

    lines = [_title("API reference", "="),
             "Generated from the docstrings. The top-level names (``ntgpy.__all__``):", "",
             ".. currentmodule:: ntgpy", "", ".. autosummary::", ""]
    lines += [f"   {n}" for n in ntgpy.__all__]
    lines.append("")
    for title, modules in sections:
        lines += [_title(title, "-"), ".. toctree::", "   :maxdepth: 1", ""]
        lines += [f"   {m}" for m in modules]
        lines.append("")
    return "\n".join(lines)


def write_pages(app) -> None:
    """builder-inited: (re)write ``docs/api`` when its content changes."""
    out = Path(app.srcdir) / "api"
    out.mkdir(exist_ok=True)
    sections = [(t, [m for m in mods if _exists(m)]) for t, mods in SECTIONS]
    sections = [(t, mods) for t, mods in sections if mods]
    pages = {"index": index_page(sections)}
    described = {m for _, mods in sections for m in mods}
    pages.update({m: module_page(m, described) for m in described})
    for stale in set(p.stem for p in out.glob("*.rst")) - set(pages):
        (out / f"{stale}.rst").unlink()
    for stem, text in pages.items():
        path = out / f"{stem}.rst"
        if not path.exists() or path.read_text() != text:
            path.write_text(text)


def _lookup(dotted: str):
    """The object a dotted name names, or None."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return None
        return obj
    return None


def _candidates(node) -> list[str]:
    """Full names a reference may mean: as written, then in its module's and class's scope."""
    target = node["reftarget"].lstrip(".~")
    module, cls = node.get("py:module"), node.get("py:class")
    names = [target]
    if module:
        names += [f"{module}.{cls}.{target}"] if cls else []
        names += [f"{module}.{target}"]
    return names


def resolve_reexport(app, env, node, contnode):
    """missing-reference: resolve a reference to ntgpy's one description of the object.

    ``ntgpy.X`` through a re-export (the object is described where it is defined or exported);
    a short name (``Agent`` in a module that imports it, ``OptimalControlProblem.nlp``) when
    exactly one described object has that name as its last components. Anything else stays
    a warning.
    """
    if node.get("refdomain") != "py":
        return None
    domain = env.get_domain("py")
    documented = getattr(env, "ntgpy_documented", {})
    name = None
    for candidate in _candidates(node):
        obj = _lookup(candidate) if candidate.startswith("ntgpy.") else None
        if obj is not None and id(obj) in documented:
            name = documented[id(obj)]
            break
    if name is None:
        suffix = "." + node["reftarget"].lstrip(".~")
        matches = [n for n, e in domain.objects.items()
                   if n.endswith(suffix) and not e.aliased and n.startswith("ntgpy.")]
        if len(matches) != 1:
            return None
        name = matches[0]
    entry = domain.objects[name]
    ref = nodes.reference("", "", internal=True, reftitle=name,
                          refuri=app.builder.get_relative_uri(node["refdoc"], entry.docname)
                          + "#" + entry.node_id)
    ref.append(contnode)
    return ref


_LITERAL = re.compile(r"(``.+?``|:math:`[^`]*`|`[^`]*`_?)", re.DOTALL)


def plain_bars(app, what, name, obj, options, lines):
    """autodoc-process-docstring: ntgpy's docstrings define no reST substitutions, so a bar
    outside literals and roles is text (``|u_i| <= 1``, ``||z||``), not a substitution
    reference; doctest lines are left as they are.

    Also drops a docstring a method inherits from outside ntgpy (``InProcessExecutor.map``
    would otherwise show ``concurrent.futures.Executor``'s, which is not written in reST).
    """
    if what in ("method", "attribute", "property") and getattr(obj, "__doc__", None) is None:
        owner = _lookup(name.rpartition(".")[0])
        attr = name.rpartition(".")[2]
        source = next((c for c in inspect.getmro(owner) if attr in vars(c)
                       and getattr(vars(c)[attr], "__doc__", None)), None) \
            if inspect.isclass(owner) else None
        if source is not None and not source.__module__.startswith("ntgpy"):
            lines[:] = []
            return
    text = "\n".join(lines)
    if "|" not in text:
        return
    parts = _LITERAL.split(text)     # literals may run over a line break
    parts[::2] = ["\n".join(line if line.lstrip().startswith((">>>", "...")) else
                            line.replace("|", r"\|") for line in p.split("\n"))
                  for p in parts[::2]]
    lines[:] = "".join(parts).split("\n")


def index_documented(app, env):
    """env-updated: map each described object (by identity) to the name it is described under."""
    documented = {}
    for name, entry in env.get_domain("py").objects.items():
        target = _lookup(name)
        if not entry.aliased and entry.objtype in ("class", "function", "module", "exception",
                                                   "method"):
            documented.setdefault(id(target), name)
    env.ntgpy_documented = documented


def setup(app):
    app.connect("builder-inited", write_pages)
    app.connect("env-updated", index_documented)
    app.connect("autodoc-process-docstring", plain_bars)
    app.connect("missing-reference", resolve_reexport)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
