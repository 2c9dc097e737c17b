#!/usr/bin/env python3
"""The import graph between source files, checked: no circle between the
files of one crate, and no crate depending on one above it.

    python3 scripts/check-imports.py              # check; exit 1 on a circle
    python3 scripts/check-imports.py --floors     # also print each crate's files by floor
    python3 scripts/check-imports.py --self-test  # the checker on a made-up crate with a circle

An edge A -> B means that file A names an item of file B's module outside
its tests: `use crate::b::X`, `crate::b::f()`, `super::X`, `self::b`, or a
child module's path (`pub use b::X` in the parent). Declaring `mod b;` is
not an import. Circles are strongly connected components of two or more
files; each is printed with the names that tie it.

Rust's compiler accepts circles between modules of one crate, so nothing
else catches them; rustc's own output has no import graph, and no crate on
the registry reports one at file level without building, so this reads the
sources as text. Its lexer knows comments, strings, raw strings and char
literals, enough to find `#[cfg(test)]` modules and paths in real code.
"""

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# Crate source roots, lowest first: a crate may depend only on crates
# before it (Cargo forbids cycles; this also forbids an upward edge such
# as core depending on the dataset crate).
CRATES = [
    ("dronedar-core", "core", "core/src/lib.rs", []),
    ("dronedar-dataset", "dataset", "dataset/src/lib.rs", ["dronedar-core"]),
    ("dronedar-trainer", "trainer", "trainer/src/lib.rs", ["dronedar-core", "dronedar-dataset"]),
    ("dronedar-server", ".", "src/lib.rs", ["dronedar-core"]),
]

IDENT = r"[A-Za-z_][A-Za-z0-9_]*"


def strip(text):
    """Source with comments and literals blanked (same length, newlines kept)."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        nxt = text[i + 1] if i + 1 < n else ""
        if c == "/" and nxt == "/":
            j = text.find("\n", i)
            j = n if j < 0 else j
            out.append(" " * (j - i))
            i = j
        elif c == "/" and nxt == "*":
            depth, j = 1, i + 2
            while j < n and depth:
                if text.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif text.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append(re.sub(r"[^\n]", " ", text[i:j]))
            i = j
        elif c == "r" and re.match(r'r#*"', text[i:i + 258]) and not re.match(r"\w", text[i - 1:i] or " "):
            hashes = re.match(r"r(#*)\"", text[i:]).group(1)
            end = text.find('"' + hashes, i + 2 + len(hashes))
            j = n if end < 0 else end + 1 + len(hashes)
            out.append('""' + re.sub(r"[^\n]", " ", text[i + 2:j]))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            j = min(j + 1, n)
            out.append('"' + re.sub(r"[^\n]", " ", text[i + 1:j - 1]) + '"')
            i = j
        elif c == "'":
            # A char literal ('a', '\n', '\u{1F600}') or a lifetime ('a).
            m = re.match(r"'(\\u\{[0-9a-fA-F]+\}|\\.|[^\\'])'", text[i:i + 12])
            if m:
                out.append("' '" + " " * (len(m.group(0)) - 3))
                i += len(m.group(0))
            else:
                out.append(c)
                i += 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def without_tests(code):
    """`code` (already stripped) with every `#[cfg(test)]` item blanked."""
    while True:
        m = re.search(r"#\[cfg\(test\)\]\s*(pub(\([^)]*\))?\s+)?mod\s+" + IDENT + r"\s*\{", code)
        if not m:
            m = re.search(r"#\[cfg\(test\)\]\s*(pub(\([^)]*\))?\s+)?(use|mod)\b[^;{]*;", code)
            if not m:
                return code
            code = code[: m.start()] + re.sub(r"[^\n]", " ", m.group(0)) + code[m.end():]
            continue
        depth, j = 0, m.end() - 1
        while j < len(code):
            if code[j] == "{":
                depth += 1
            elif code[j] == "}":
                depth -= 1
                if depth == 0:
                    break
            j += 1
        code = code[: m.start()] + re.sub(r"[^\n]", " ", code[m.start():j + 1]) + code[j + 1:]


def expand_use(tree):
    """`crate::{a::B, c::{D, self}}` -> ['crate::a::B', 'crate::c::D', 'crate::c']."""
    tree = re.sub(r"\s+", "", tree)
    brace = tree.find("{")
    if brace < 0:
        return [re.sub(r"\bas\w+$", "", tree)] if tree else []
    prefix, inner = tree[:brace], tree[brace + 1:-1]
    parts, depth, start = [], 0, 0
    for k, ch in enumerate(inner):
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(inner[start:k])
            start = k + 1
    parts.append(inner[start:])
    paths = []
    for p in parts:
        if not p:
            continue
        if p == "self":
            paths.append(prefix.rstrip(":"))
        else:
            paths.extend(expand_use(prefix + p))
    return paths


class Crate:
    def __init__(self, name, root_file):
        self.name = name
        self.root = Path(root_file) if Path(root_file).is_absolute() else ROOT / root_file
        self.files = {}  # module path tuple -> file
        self.children = {}  # module path tuple -> set of child names
        self._walk((), self.root)

    def _walk(self, path, file):
        self.files[path] = file
        code = without_tests(strip(file.read_text()))
        self.children[path] = set()
        base = file.parent if file.name in ("lib.rs", "main.rs", "mod.rs") else file.with_suffix("")
        for m in re.finditer(r"(?:#\[path\s*=\s*\"([^\"]+)\"\]\s*)?(?:pub(?:\([^)]*\))?\s+)?\bmod\s+(" + IDENT + r")\s*;", code):
            child = m.group(2)
            self.children[path].add(child)
            for cand in (base / f"{child}.rs", base / child / "mod.rs"):
                if cand.exists():
                    self._walk(path + (child,), cand)
                    break

    def resolve(self, here, segments):
        """The module path a path written in module `here` points into."""
        if not segments:
            return None
        head = segments[0]
        if head == "crate":
            mod, rest = (), segments[1:]
        elif head == "super":
            mod, rest = here, segments
            while rest and rest[0] == "super":
                mod, rest = mod[:-1], rest[1:]
        elif head == "self":
            mod, rest = here, segments[1:]
        elif head in self.children.get(here, ()):
            mod, rest = here, segments
        else:
            return None  # std, an extern crate, or a local item
        for seg in rest:
            if mod + (seg,) in self.files:
                mod = mod + (seg,)
            else:
                break
        return mod

    def edges(self):
        """{(from_file, to_file): set of names}."""
        found = {}
        for here, file in self.files.items():
            code = without_tests(strip(file.read_text()))
            paths = []
            for m in re.finditer(r"\buse\s+([^;]+);", code):
                paths.extend(expand_use(m.group(1)))
            rest = re.sub(r"\buse\s+[^;]+;", " ", code)
            for m in re.finditer(r"(?<![\w:])((?:" + IDENT + r")(?:::" + IDENT + r")+)", rest):
                paths.append(m.group(1))
            for p in paths:
                segs = tuple(s for s in p.split("::") if s)
                target = self.resolve(here, segs)
                if target is None or target == here:
                    continue
                # A parent naming its own child only to declare or reach it
                # through `self::child` is an edge like any other.
                to = self.files[target]
                found.setdefault((file, to), set()).add(segs[-1])
        return found


def circles(nodes, edges):
    """Strongly connected components of two or more nodes (Tarjan)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]
    succ = {n: [] for n in nodes}
    for a, b in edges:
        succ[a].append(b)

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in succ[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in nodes:
        if v not in index:
            visit(v)
    return out


def floors(nodes, edges):
    """Each file's floor: 1 + the highest floor it imports (leaves are 1)."""
    succ = {n: [b for a, b in edges if a == n] for n in nodes}
    memo = {}

    def floor(v):
        if v not in memo:
            memo[v] = 0
            memo[v] = 1 + max((floor(w) for w in succ[v]), default=0)
        return memo[v]

    return {v: floor(v) for v in nodes}


def crate_deps(manifest_dir):
    """Workspace crates a manifest depends on (normal and build, not dev)."""
    text = (ROOT / manifest_dir / "Cargo.toml").read_text()
    deps, section = set(), None
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("["):
            section = s.strip("[]")
            continue
        m = re.match(r"(dronedar-[a-z]+)\s*[.=]", s)
        if m and section in ("dependencies", "build-dependencies"):
            deps.add(m.group(1))
    return deps


def self_test():
    """A circle hidden among the things the checker must not count (a test
    module, a string, a comment, a lifetime) is found; the same crate
    without it is clean."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp)
        (src / "lib.rs").write_text("mod a;\nmod b;\nmod c;\npub use a::A;\n")
        (src / "a.rs").write_text(
            "use crate::b::B;\npub struct A<'x>(&'x B);\n"
            "const S: &str = \"crate::c::C\"; // crate::c::C\nconst Q: char = '\\'';\n"
        )
        (src / "b.rs").write_text("pub struct B;\n#[cfg(test)]\nmod tests {\n    use crate::a::A;\n}\n")
        (src / "c.rs").write_text("/* crate::a */ pub fn f() -> super::b::B { super::b::B }\n")
        crate = Crate("self-test", src / "lib.rs")
        nodes = sorted(set(crate.files.values()))
        edges = crate.edges()
        names = {(a.name, b.name) for a, b in edges}
        assert names == {("lib.rs", "a.rs"), ("a.rs", "b.rs"), ("c.rs", "b.rs")}, names
        assert circles(nodes, edges) == [], "a test module, string or comment counted"
        (src / "b.rs").write_text("pub struct B(crate::c::C);\n")
        (src / "c.rs").write_text("pub struct C;\nfn f(_: super::b::B) {}\n")
        comps = circles(nodes, crate.edges())
        assert [[f.name for f in c] for c in comps] == [["b.rs", "c.rs"]], comps
    print("check-imports self-test: ok")


def main():
    if "--self-test" in sys.argv[1:]:
        self_test()
        return
    show = "--floors" in sys.argv[1:]
    failed = False
    for name, manifest_dir, root_file, allowed in CRATES:
        upward = crate_deps(manifest_dir) - set(allowed) - {name}
        if upward:
            print(f"{name}: depends on {sorted(upward)}, above it or not allowed ({allowed})")
            failed = True
        crate = Crate(name, root_file)
        nodes = sorted(set(crate.files.values()))
        edges = crate.edges()
        rel = lambda f: f.relative_to(ROOT).as_posix()  # noqa: E731
        comps = circles(nodes, edges)
        for comp in comps:
            failed = True
            print(f"{name}: circle of {len(comp)} files:")
            members = set(comp)
            for (a, b), names in sorted(edges.items()):
                if a in members and b in members:
                    print(f"  {rel(a)} -> {rel(b)}: {', '.join(sorted(names))}")
        if show:
            fl = floors(nodes, edges) if not comps else {}
            print(f"{name}: {len(nodes)} files, {len(edges)} imports, {len(comps)} circles")
            for f in sorted(nodes, key=lambda f: (-fl.get(f, 0), rel(f))):
                print(f"  floor {fl.get(f, 0):2}  {rel(f)}")
        else:
            print(f"{name}: {len(nodes)} files, {len(edges)} imports, {len(comps)} circles")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
