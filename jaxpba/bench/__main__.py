"""``python -m jaxpba.bench NAME [options]``: run one benchmark, print its JSON on stdout."""
import importlib
import pkgutil
import sys

from . import common


def available():
    import jaxpba.bench as pkg
    return sorted(m.name for m in pkgutil.iter_modules(pkg.__path__)
                  if m.name not in ("common",) and not m.name.startswith("_"))


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    names = available()
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in names:
        print(f"usage: python -m jaxpba.bench NAME [options]\nbenchmarks: {', '.join(names)}", file=sys.stderr)
        return 2
    mod = importlib.import_module(f"jaxpba.bench.{argv[0]}")
    doc = mod.main(argv[1:])
    print(common.dumps(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
