"""`rtctl dbc`: write the DBC (CAN message database) of one node, generated from the protocol tables."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    from rtctl.drivers.wire import protocol

    p = sub.add_parser("dbc", help="write the DBC file of a CAN node (for cantools, SavvyCAN, ...)",
                       description="Write the DBC of the CAN messages for one node: frame ids "
                                   "node_id << 5 | cmd_id. The shipped configs/rtctl.dbc is node "
                                   f"{protocol.DEFAULT_NODE_ID}; use this for a board with another node_id.")
    p.add_argument("--node-id", type=int, default=protocol.DEFAULT_NODE_ID, metavar="N",
                   help=f"CAN node id, 0..{protocol.MAX_NODE_ID}")
    p.add_argument("--out", metavar="FILE", help="write here (default: standard output)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from rtctl.drivers.wire import can_codec
    from rtctl.drivers.base import ProtocolError
    from rtctl.core.schema import ConfigError

    from rtctl.core.extras import require

    require("dbc", "rtctl dbc")
    try:
        text = can_codec.dbc_text(args.node_id)
    except ProtocolError as exc:
        raise ConfigError(f"--node-id: {exc}") from None
    if args.out is None:
        print(text, end="")
        return 0
    from rtctl.telemetry.logfile import open_log

    f = open_log(args.out, overwrite=args.overwrite, what="--out")
    try:
        f.write(text)
    except OSError as exc:
        raise ConfigError(f"--out {args.out}: cannot write: {exc.strerror or exc}") from None
    finally:
        try:
            f.close()
        except OSError:
            pass
    return 0
