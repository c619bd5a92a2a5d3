"""Write the README's format table from the format table (skinning/exchange/formats.py).

    python docs/make_readme.py
"""

from __future__ import annotations

import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from skinning.exchange.formats import markdown_table  # noqa: E402


def main() -> None:
    path = os.path.join(ROOT, "README.md")
    with open(path, encoding="utf-8") as handle:
        text = handle.read()
    block = f"<!-- formats:start -->\n{markdown_table()}\n<!-- formats:end -->"
    text, n = re.subn(r"<!-- formats:start -->.*?<!-- formats:end -->", lambda m: block, text, flags=re.S)
    if n != 1:
        raise SystemExit("README.md: no <!-- formats:start --> ... <!-- formats:end --> block")
    with open(path, "w", encoding="utf-8") as handle:
        handle.write(text)
    print("README.md: format table written")


if __name__ == "__main__":
    main()
