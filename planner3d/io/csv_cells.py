"""Text cells of an exported CSV made inert for spreadsheet tools (CSV formula injection, OWASP).

A spreadsheet opening a CSV runs a cell that starts with ``=``, ``+``, ``-`` or ``@`` (and, in
some tools, a tab or carriage return first) as a formula: a point named ``=HYPERLINK(...)``
would run on the reader's machine. OWASP's advice: prefix such a cell with a single quote,
which the tool shows as text; the csv module's quoting then handles quotes and separators.
Only free text (names) goes through here, never the numbers (a negative coordinate stays a number).
"""

from __future__ import annotations

#: First characters that make a spreadsheet cell a formula (OWASP "CSV Injection").
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def spreadsheet_text(value: str) -> str:
    """``value`` as a CSV text cell no spreadsheet evaluates: a leading ``'`` if it starts like a formula."""
    return "'" + value if value.startswith(FORMULA_STARTS) else value
