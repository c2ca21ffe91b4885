"""``sgm-study build|serve|report``: the paper's user study (Table 5).

  sgm-study build ckpts=[a.ckpt,b.ckpt] names=[CSGN,CSGN+M+G] data.root=DIR n=10 out=STUDY
      samples the same n test conditions for every checkpoint plus the ground truth, renders
      blinded clips and writes the study folder (keys: configs/study.yaml)
  sgm-study serve STUDY [--host 127.0.0.1] [--port 8000] [--invite-only] [--public] [--allow-host NAME]
      the rating page at http://HOST:PORT/ (ratings go to STUDY/ratings.sqlite); a rater gets a
      token at the first visit (kept by the browser), or an invitation link; a host other than
      this machine only with --public (other machines can then reach the page)
  sgm-study invite STUDY NAME [NAME ...] [--url http://HOST:PORT] [--renew]
      one personal link per rater (the only way in when served with --invite-only)
  sgm-study report STUDY [--out DIR]
      Table 5 (mean (std) per method and score), rater counts and Krippendorff's alpha,
      as STUDY/report.md and report.json
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from sgm.cli.common import one_line_errors

PROG = "sgm-study"


def _compose(overrides: list[str]):
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from sgm.config import compose

    bad = [a for a in overrides if "=" not in a]
    if bad:
        raise ValueError(f"{bad[0]!r}: give key=value (keys: configs/study.yaml)")
    try:
        return compose("study", overrides)
    except (HydraException, OmegaConfBaseException) as e:
        raise ValueError(str(e).strip().splitlines()[0]) from None


def _build(argv: list[str]) -> None:
    from sgm.study.build import build_study

    logging.getLogger("matplotlib").setLevel(logging.WARNING)
    res = build_study(_compose(argv))
    print(json.dumps(res))
    print(f"{PROG}: {res['clips']} clips ({res['conditions']} conditions x {len(res['methods'])} methods) -> "
          f"{res['out']}; rate them with: {PROG} serve {res['out']}", file=sys.stderr)


def _serve(argv: list[str]) -> None:
    from sgm.study.server import is_loopback, make_server

    p = argparse.ArgumentParser(prog=f"{PROG} serve", description="the rating page of a study folder")
    p.add_argument("study")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: this machine only)")
    p.add_argument("--port", type=int, default=8000, help="port (0: any free port)")
    p.add_argument("--public", action="store_true", help="allow a --host that other machines can reach")
    p.add_argument("--invite-only", action="store_true", help="only raters with a link from sgm-study invite")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="another name or address raters use to reach the server (Host header); repeatable")
    a = p.parse_args(argv)
    if not 0 <= a.port <= 65535:
        raise ValueError(f"--port {a.port}: give a port from 0 to 65535 (0: any free port)")
    try:
        server = make_server(a.study, a.host, a.port, public=a.public, invite_only=a.invite_only,
                             allow_hosts=a.allow_host)
    except OSError as e:
        raise ValueError(f"cannot listen on {a.host}:{a.port}: {e.strerror or e}") from None
    host, port = server.server_address[:2]
    if not is_loopback(a.host):
        names = sorted(server.RequestHandlerClass.hosts)
        print(f"{PROG}: warning: listening on {host}:{port}, reachable from other machines: anyone who reaches "
              f"it can open the page{'' if a.invite_only else ' and rate under a new name (add --invite-only)'}; "
              f"raters must use one of {', '.join(names)} "
              f"(--allow-host adds one)", file=sys.stderr, flush=True)
    print(f"{PROG}: serving {a.study} at http://{host}:{port}/ (ratings -> {server.study.db_path}); Ctrl-C stops",
          file=sys.stderr, flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()


def _report(argv: list[str]) -> None:
    from sgm.study.report import study_report

    p = argparse.ArgumentParser(prog=f"{PROG} report", description="Table 5 of a study's ratings")
    p.add_argument("study")
    p.add_argument("--out", default=None, help="folder for report.md / report.json (default: the study folder)")
    a = p.parse_args(argv)
    rep = study_report(a.study, a.out)
    print(rep["markdown"])
    print(f"{PROG}: report of {rep['ratings']} ratings by {rep['raters']} raters -> {rep['out']}/report.md, "
          f"report.json", file=sys.stderr)


def _invite(argv: list[str]) -> None:
    from sgm.study.server import Study

    p = argparse.ArgumentParser(prog=f"{PROG} invite", description="a personal rating link per rater")
    p.add_argument("study")
    p.add_argument("names", nargs="+", metavar="NAME")
    p.add_argument("--url", default="http://127.0.0.1:8000", help="the address raters open (sgm-study serve's)")
    p.add_argument("--renew", action="store_true", help="replace the token of a name that has one")
    a = p.parse_args(argv)
    tokens = Study(a.study).invite(a.names, renew=a.renew)
    for name, token in tokens.items():
        print(f"{name}\t{a.url.rstrip('/')}/#t={token}")
    print(f"{PROG}: {len(tokens)} link(s); give each rater only their own (it is their key to their scores)",
          file=sys.stderr)


COMMANDS = {"build": _build, "serve": _serve, "invite": _invite, "report": _report}


def _main(argv: list[str]) -> None:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip(), file=sys.stdout if argv else sys.stderr)
        sys.exit(0 if argv else 2)
    if argv[0] not in COMMANDS:
        raise ValueError(f"{argv[0]!r} is not a command; choose one of {', '.join(COMMANDS)}")
    COMMANDS[argv[0]](argv[1:])


def main() -> None:
    one_line_errors(PROG)(_main)(sys.argv[1:])


if __name__ == "__main__":
    main()
