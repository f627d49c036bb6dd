#!/usr/bin/env python3
"""Types commands into Betaflight's CLI over its MSP port, as a user would in
the Configurator's CLI tab: `#` enters the CLI, then each command in turn,
each awaited until the firmware has answered it.

    scripts/betaflight-cli.py [--port 5761] "set serial_update_rate_hz = 1000" save

`save` writes the settings and reboots (a SITL then exits). Used by
scripts/betaflight-sitl to make the SITL's settings file.
"""
import argparse
import socket
import sys
import time


def read_until(sock, texts, limit):
    """Reads until one of `texts` (bytes) arrived; returns what was read."""
    seen, end = b"", time.time() + limit
    while not any(t in seen for t in texts):
        if time.time() > end:
            sys.exit(f"betaflight-cli: no {texts[0]!r} within {limit} s; got {seen[-200:]!r}")
        try:
            data = sock.recv(4096)
        except socket.timeout:
            continue
        if not data:
            return seen
        seen += data
    return seen


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=5761)
    p.add_argument("commands", nargs="+")
    a = p.parse_args()
    end = time.time() + 20
    while True:
        try:
            sock = socket.create_connection((a.host, a.port), timeout=1)
            break
        except OSError as e:
            if time.time() > end:
                sys.exit(f"betaflight-cli: {a.host}:{a.port}: {e} (is another SITL holding the port?)")
            time.sleep(0.2)
    sock.settimeout(0.5)
    sock.sendall(b"#")
    print(read_until(sock, [b"Entering CLI"], 10).decode(errors="replace").strip())
    for command in a.commands:
        sock.sendall(command.encode() + b"\n")
        # `save` ends with a reboot (the port closes); others with a prompt.
        expect = [b"Rebooting"] if command == "save" else [b"\n# ", b"\r\n# "]
        out = read_until(sock, expect, 10).decode(errors="replace")
        print(out.strip())
        if "Invalid" in out or "ERROR" in out:
            sys.exit(f"betaflight-cli: {command!r} refused: {out.strip()!r}")


if __name__ == "__main__":
    main()
