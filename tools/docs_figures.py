"""The docs pages' figure helper: a matplotlib figure as an inline PNG with its caption.

The executed tutorials call ``show(fig, caption)`` in blocks with ``html="true"``; the mkdocs hook
and the docs test put this folder on ``sys.path``.
"""

from __future__ import annotations

import base64
import html
import inspect
import io


def show(fig, caption: str, dpi: int = 80) -> None:
    """Print ``fig`` as an HTML figure (a base64 PNG, so the page needs no separate file)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    data = base64.b64encode(buf.getvalue()).decode()
    text = html.escape(caption)
    # markdown-exec captures a block's output through the `print` it puts in the block's globals,
    # not through sys.stdout: print with the caller's
    out = inspect.currentframe().f_back.f_globals.get("print", print)
    out(f'<figure><img alt="{text}" src="data:image/png;base64,{data}"/><figcaption>{text}</figcaption></figure>')
