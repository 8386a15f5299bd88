"""Small helpers the benchmark scripts share for writing their tables into Markdown files."""

from pathlib import Path


def write_between_markers(path: Path, text: str, begin: str, end: str) -> None:
    """Put ``text`` between the ``begin`` and ``end`` markers of ``path`` (append if absent)."""
    document = path.read_text() if path.exists() else ''
    block = f'{begin}\n{text}\n{end}'
    if begin in document and end in document:
        head, rest = document.split(begin, 1)
        document = head + block + rest.split(end, 1)[1]
    else:
        document = document + ('\n' if document else '') + block + '\n'
    path.write_text(document)
