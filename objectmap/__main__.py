import sys


def _entry() -> int:
    # Ctrl-C while the command line itself is being imported still exits 130
    # without a traceback; main() covers everything after.
    try:
        from objectmap.cli import main
    except KeyboardInterrupt:
        print("objectmap: interrupted", file=sys.stderr)
        return 130
    return main()


sys.exit(_entry())
