#!/usr/bin/env python3
"""
Apply the mechanical part of ament_flake8 / ament_pep257 to Python files.

Usage (from the repository root, with the venv's Python):

    .venv/bin/python tools/lint_fix.py                 # fix cdpr_fk/ and cdpr_msgs_py/
    .venv/bin/python tools/lint_fix.py --check         # only say what would change
    .venv/bin/python tools/lint_fix.py --no-report PATH...

What it changes, token by token (standard library only: tokenize and ast), and
only where the result is certain:

- Q000: a double-quoted string (also r/b/f/u prefixed) becomes single-quoted
  when its body contains no single quote, so no new escape is needed.
  Triple-quoted strings and docstrings are left as they are.
- Docstrings (module, class, function; triple double quotes):
  D213 the summary moves to the second line; D209 the closing quotes go on
  their own line; D210 whitespace next to the quotes is removed; D205 a
  summary that runs over several lines is joined into one line when it fits
  in 99 columns, and a blank line separates it from the description; D400 a
  summary that ends in a letter, digit or closing bracket gets a period;
  D403 an all-lowercase first word is capitalized; D413 a blank line goes
  before the closing quotes when the docstring has a section (Args:,
  Returns:, ...); D200 a docstring left with one line becomes a one-liner
  when it fits.
- I101: the names of a `from x import a, b` are put in the order
  flake8-import-order asks for (taken from its message); I100/I201: in a file
  where the linter reports them, each block of module-level imports is
  sorted in google style (see fix_import_order).

Run twice, it changes nothing the second time. Afterwards it runs
ament_flake8 and ament_pep257 (when installed) on the same paths and prints
the remaining findings grouped by file, with a count per code: those need a
person (long lines, imperative mood, import order, names, ...); see
tools/LINT.md.
"""

import argparse
import ast
import io
import os
from pathlib import Path
import re
import subprocess
import sys
import tokenize

MAX_LINE = 99
DEFAULT_PATHS = ('cdpr_fk', 'cdpr_msgs_py')
STRING_PREFIX = re.compile(r'^([A-Za-z]*)')
FINDING = re.compile(r'^(?P<path>[^:\s][^:]*\.py):(?P<line>\d+)(?::(?P<col>\d+))?'
                     r'(?: (?:in|at) [^:]+)?:? (?P<code>[A-Z]\d{3}):? (?P<message>.*)$')
I101_MESSAGE = re.compile(r'Should be (.+)$')
SKIPPED_DIRS = {'.git', '.venv', '__pycache__', 'build', 'install', 'log'}

# pydocstyle's section names (numpy and google conventions) for D413.
SECTION_NAMES = {name.lower() for name in (
    'Short Summary', 'Extended Summary', 'Parameters', 'Returns', 'Yields',
    'Other Parameters', 'Raises', 'See Also', 'Notes', 'References', 'Examples',
    'Attributes', 'Methods', 'Args', 'Arguments', 'Attention', 'Caution', 'Danger',
    'Error', 'Example', 'Hint', 'Important', 'Keyword Args', 'Keyword Arguments',
    'Note', 'Return', 'Tip', 'Todo', 'Warning', 'Warnings', 'Warns', 'Yield')}
SECTION_PUNCTUATION = (',', ';', '.', '-', '\\', '/', ']', '}', ')')
# A summary ending in one of these gets a period (D400); others (':', '?', ...)
# are left to a person.
PERIOD_AFTER = re.compile(r'[\w)\]}`\'"]$')
LIST_ITEM = re.compile(r'^([-*+]|\d+[.)]|:\w)')

MANUAL_HINTS = {
    'A003': 'rename the attribute, or `# noqa: A003` where a message field needs the name',
    'C408': "write dict(a=1) as {'a': 1}",
    'D205': 'the summary runs over several lines: reword it to one line (<= 99 columns)',
    'D400': 'end the summary with a period (or reword a summary that ends with a colon)',
    'D415': 'end the summary with a period (or reword a summary that ends with a colon)',
    'E128': 'indent the continuation line under the opening bracket',
    'E302': 'two blank lines before a top-level def or class',
    'D401': 'rephrase the summary in the imperative mood (Return ..., Compute ...)',
    'D403': 'rephrase so the first word is a capitalized word',
    'D417': 'describe every argument in the Args: section',
    'E501': 'wrap the line at 99 columns',
    'E741': 'rename the variable (l -> length, ...)',
    'F401': 'remove the unused import',
    'I100': 'an import after code or next to a comment: move it by hand (google style)',
    'I201': 'put a blank line between import groups',
}


def iter_python_files(paths):
    """
    Yield the .py files under the given files or directories.

    Directories are walked recursively, skipping build and cache directories.
    """
    for path in map(Path, paths):
        if path.is_file():
            yield path
            continue
        for root, dirs, files in os.walk(path):
            dirs[:] = sorted(d for d in dirs if d not in SKIPPED_DIRS
                             and not d.endswith('.egg-info'))
            for name in sorted(files):
                if name.endswith('.py'):
                    yield Path(root) / name


def line_offsets(source):
    """Return the offset in `source` of the start of each line (1-based index)."""
    offsets = [0, 0]
    for line in source.splitlines(keepends=True):
        offsets.append(offsets[-1] + len(line))
    return offsets


def string_tokens(source):
    """
    Yield (start, end, text) for every string literal of `source`.

    start and end are (row, col) as tokenize gives them. On Python >= 3.12 an
    f-string arrives as FSTRING_START ... FSTRING_END and is merged into one.
    """
    fstring_start = getattr(tokenize, 'FSTRING_START', None)
    fstring_end = getattr(tokenize, 'FSTRING_END', None)
    offsets = line_offsets(source)
    depth, start = 0, None
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if fstring_start is not None and tok.type == fstring_start:
            if depth == 0:
                start = tok.start
            depth += 1
        elif fstring_end is not None and tok.type == fstring_end:
            depth -= 1
            if depth == 0:
                begin = offsets[start[0]] + start[1]
                end = offsets[tok.end[0]] + tok.end[1]
                yield start, tok.end, source[begin:end]
        elif tok.type == tokenize.STRING and depth == 0:
            yield tok.start, tok.end, tok.string


def split_string(text):
    """Return (prefix, quote, body) of a string literal's source text."""
    prefix = STRING_PREFIX.match(text).group(1)
    rest = text[len(prefix):]
    quote = rest[:3] if rest[:3] in ('"""', "'''") else rest[0]
    return prefix, quote, rest[len(quote):-len(quote)]


def single_quoted(text):
    """
    Return the literal with single quotes, or None if it should stay as it is.

    Only a double-quoted, not triple-quoted literal whose body holds no single
    quote changes: its value stays the same and it needs no new escape.
    """
    prefix, quote, body = split_string(text)
    if quote != '"' or "'" in body:
        return None
    return f"{prefix}'{body}'"


def docstring_positions(tree):
    """Return the (row, col) where each module, class or function docstring starts."""
    starts = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef,
                             ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                    and isinstance(first.value.value, str)):
                starts.add((first.value.lineno, first.value.col_offset))
    return starts


def is_section_header(lines, index):
    """
    Tell whether lines[index] is a docstring section header, as pydocstyle sees it.

    lines are the docstring's source lines, the quotes' lines included.
    """
    words = re.match(r'[\w ]+', lines[index].strip().lower())
    if words is None or words.group() not in SECTION_NAMES:
        return False
    name = re.match(r'[\w ]+', lines[index].strip()).group()
    suffix = lines[index].strip().lstrip(name.strip()).strip()
    previous = lines[index - 1].strip()
    return (suffix in ('', ':')) and (not previous or previous.endswith(SECTION_PUNCTUATION))


def capitalize_first_word(summary):
    """Capitalize the first word (D403) when it is plain lowercase ASCII letters."""
    first, _, rest = summary.partition(' ')
    if first.isascii() and first.isalpha() and first.islower():
        return first.capitalize() + (' ' + rest if rest else '')
    return summary


def with_period(summary):
    """End the summary with a period (D400) when it ends like the end of a sentence."""
    if summary.endswith('.') or not PERIOD_AFTER.search(summary):
        return summary
    return summary + '.'


def join_summary(content, indent):
    """
    Join a summary that runs over several lines into one line (D205).

    content are the docstring's lines between the quotes' lines. The summary
    paragraph is joined up to the first line ending in a period; the rest of
    the paragraph (if any) is separated by a blank line. Returns the new
    content, or the old one where joining is not certain (a list, a section,
    indentation, a backslash) or the line would be longer than MAX_LINE.
    """
    if not content or not content[0].strip():
        return content
    end = 1
    while end < len(content) and content[end].strip():
        end += 1
    if end == 1:
        return content
    take = 1
    while take < end and not content[take - 1].rstrip().endswith('.'):
        take += 1
    parts = content[:take]
    for line in parts[1:]:
        stripped = line.strip()
        if (not line.startswith(indent) or line[len(indent):len(indent) + 1].isspace()
                or LIST_ITEM.match(stripped) or stripped.rstrip(':').lower() in SECTION_NAMES):
            return content
    if any(line.rstrip().endswith('\\') for line in parts):
        return content
    joined = indent + ' '.join(line.strip() for line in parts)
    if len(joined) > MAX_LINE:
        return content
    rest = content[take:]
    if rest and rest[0].strip():
        rest = [''] + rest
    return [joined] + rest


def fix_docstring(text, indent):
    """
    Return the docstring literal `text` in the form ament_pep257 accepts.

    indent is the whitespace before the opening quotes. Anything that is not a
    triple-double-quoted docstring is returned unchanged.
    """
    prefix, quote, body = split_string(text)
    if quote != '"""' or '\t' in body:
        return text
    lines = body.split('\n')
    if len(lines) == 1:
        summary = body.strip()
        if not summary:
            return text
        summary = with_period(capitalize_first_word(summary))
        return f'{prefix}"""{summary}"""'
    # D213: the summary starts on the second line; D210: no space after """.
    if lines[0].strip():
        lines = ['', indent + lines[0].strip()] + lines[1:]
    # D209: closing quotes on their own line.
    if lines[-1].strip():
        lines = lines[:-1] + [lines[-1].rstrip(), indent]
    content = lines[1:-1]
    if content and content[0].strip():
        content = join_summary(content, indent)
        summary = content[0].strip()
        new_summary = capitalize_first_word(summary)
        if len(content) == 1 or not content[1].strip():
            # a summary still running over several lines needs rewording, not a period
            new_summary = with_period(new_summary)
        if len(indent) + len(new_summary) <= MAX_LINE:
            content[0] = indent + new_summary
    non_blank = [line for line in content if line.strip()]
    if len(non_blank) == 1 and content[0].strip():
        one_line = f'{prefix}"""{content[0].strip()}"""'
        if len(indent) + len(one_line) <= MAX_LINE:
            return one_line
    lines = [lines[0]] + content + [lines[-1]]
    # D413: a blank line after the last section.
    has_section = any(is_section_header(lines, i) for i in range(1, len(lines) - 1))
    if has_section and lines[-2].strip():
        lines = lines[:-1] + ['', lines[-1]]
    return prefix + '"""' + '\n'.join(lines) + '"""'


def fix_source(source):
    """Return `source` with quotes and docstrings fixed (Q000, D2xx, D4xx)."""
    tree = ast.parse(source)
    docstrings = docstring_positions(tree)
    offsets = line_offsets(source)
    source_lines = source.splitlines(keepends=True)
    edits = []
    for start, end, text in string_tokens(source):
        if start in docstrings:
            indent = source_lines[start[0] - 1][:start[1]]
            new = fix_docstring(text, indent) if not indent.strip() else text
        else:
            new = single_quoted(text)
        if new is not None and new != text:
            edits.append((offsets[start[0]] + start[1], offsets[end[0]] + end[1], new))
    for begin, end, new in sorted(edits, reverse=True):
        source = source[:begin] + new + source[end:]
    return source


def fix_import_names(source, findings):
    """
    Reorder the names of from-imports as flake8-import-order's I101 asks.

    findings are (line, message) of I101 for this file. Only a plain
    `from x import a, b` or its parenthesized form without comments changes.
    """
    tree = ast.parse(source)
    lines = source.splitlines(keepends=True)
    wanted = {}
    for line, message in findings:
        match = I101_MESSAGE.search(message)
        if match:
            wanted[line] = [name.strip() for name in match.group(1).split(',')]
    for node in sorted(tree.body, key=lambda n: -n.lineno):
        if not isinstance(node, ast.ImportFrom) or node.lineno not in wanted:
            continue
        names = {a.name: a for a in node.names}
        order = wanted[node.lineno]
        if sorted(order) != sorted(names):
            continue
        old = ''.join(lines[node.lineno - 1:node.end_lineno])
        if '#' in old or ';' in old:
            continue
        indent = old[:len(old) - len(old.lstrip())]
        module = '.' * node.level + (node.module or '')
        parts = [n if names[n].asname is None else f'{n} as {names[n].asname}' for n in order]
        new = f'{indent}from {module} import {", ".join(parts)}\n'
        if len(new.rstrip('\n')) > MAX_LINE:
            new = f'{indent}from {module} import (\n'
            new += ''.join(f'{indent}    {part},\n' for part in parts) + f'{indent})\n'
        lines[node.lineno - 1:node.end_lineno] = [new]
    return ''.join(lines)


def import_key(node):
    """
    Return flake8-import-order's google-style sort key of an import statement.

    (group, level, module names, imported names), each name as (lower, name);
    group 0 __future__, 10 stdlib, 20 third party (ament sets no
    application-import-names, so our own packages are third party too), 50
    relative.
    """
    def name_key(name):
        return (name.lower(), name)
    if isinstance(node, ast.Import):
        modules, names, level = [a.name for a in node.names], [], 0
    else:
        modules, names, level = [node.module or ''], [a.name for a in node.names], node.level
    top = modules[0].split('.')[0]
    if level:
        group = 50
    elif top == '__future__':
        group = 0
    elif top in sys.stdlib_module_names:
        group = 10
    else:
        group = 20
    return (group, level, [name_key(m) for m in modules], [name_key(n) for n in names])


def import_blocks(tree, lines):
    """
    Yield runs of module-level import statements that only blank lines separate.

    A run that has a comment line or a `;` between or inside its statements
    is not yielded (moving it could detach the comment from its import).
    """
    run = []
    for node in tree.body + [None]:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            if run:
                between = lines[run[-1].end_lineno:node.lineno - 1]
                if any(line.strip() for line in between):
                    yield run
                    run = []
            run.append(node)
            continue
        if len(run) > 1:
            text = lines[run[0].lineno - 1:run[-1].end_lineno]
            if not any(line.lstrip().startswith('#') or ';' in line for line in text):
                yield run
        run = []


def fix_import_order(source):
    """
    Sort each block of module-level imports as flake8-import-order's google style wants.

    Fixes I100 (order) and I201 (a blank line between groups): one group each
    for __future__, stdlib, third party and relative imports, separated by one
    blank line, each sorted by module name, case-insensitively. A statement
    keeps its own lines (and a comment at their end).
    """
    tree = ast.parse(source)
    lines = source.splitlines(keepends=True)
    for run in reversed(list(import_blocks(tree, lines))):
        ordered = sorted(run, key=import_key)
        new, group = [], None
        for node in ordered:
            key = import_key(node)
            if group is not None and key[0] != group:
                new.append('\n')
            group = key[0]
            new.extend(lines[node.lineno - 1:node.end_lineno])
        old = lines[run[0].lineno - 1:run[-1].end_lineno]
        if ''.join(new) != ''.join(old):
            lines[run[0].lineno - 1:run[-1].end_lineno] = new
    return ''.join(lines)


def run_linters(paths):
    """
    Run ament_flake8 and ament_pep257 on `paths`; return the findings.

    Each finding is (linter, path, line, col, code, message). Returns None when
    the linters are not installed.
    """
    commands = {
        'flake8': 'from ament_flake8.main import main; sys.exit(main())',
        'pep257': 'from ament_pep257.main import main; sys.exit(main())',
    }
    findings = []
    for linter, code in commands.items():
        proc = subprocess.run([sys.executable, '-c', 'import sys; ' + code, *paths],
                              capture_output=True, text=True)
        if 'ModuleNotFoundError' in proc.stderr:
            return None
        for line in (proc.stdout + proc.stderr).splitlines():
            match = FINDING.match(line)
            if match:
                findings.append((linter, os.path.normpath(match['path']), int(match['line']),
                                 int(match['col'] or 0), match['code'], match['message']))
    return findings


def print_report(findings):
    """Print the findings grouped by file, then a count per code with a hint."""
    by_file = {}
    for finding in findings:
        by_file.setdefault(finding[1], []).append(finding)
    for path in sorted(by_file):
        print(f'\n{path}: {len(by_file[path])}')
        for linter, _, line, col, code, message in sorted(by_file[path],
                                                          key=lambda f: (f[2], f[4])):
            where = f'{line}:{col}' if col else f'{line}'
            print(f'  {where:>8} {code} {message} [{linter}]')
    counts = {}
    for finding in findings:
        counts[finding[4]] = counts.get(finding[4], 0) + 1
    print(f'\n{len(findings)} findings left (ament_flake8 + ament_pep257):')
    for code in sorted(counts):
        print(f'  {counts[code]:4d} {code}  {MANUAL_HINTS.get(code, "")}')


def fix_files(files, check):
    """Fix (or, with check, only compare) each file; return the changed ones."""
    changed = []
    for path in files:
        source = path.read_text(encoding='utf-8')
        try:
            fixed = fix_source(source)
        except (SyntaxError, tokenize.TokenError) as error:
            print(f'{path}: not changed, cannot parse it: {error}', file=sys.stderr)
            continue
        if fixed != source:
            changed.append(path)
            if not check:
                write_atomically(path, fixed)
    return changed


def write_atomically(path, text):
    """Write `text` to `path` through a temporary file and a rename."""
    tmp = path.with_name(path.name + '.lint_fix.tmp')
    tmp.write_text(text, encoding='utf-8')
    os.chmod(tmp, path.stat().st_mode)
    os.replace(tmp, path)


def main(argv=None):
    """Fix the files, fix I101 from the linters' messages, print what is left."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('paths', nargs='*', default=list(DEFAULT_PATHS),
                        help='files or directories (default: %(default)s)')
    parser.add_argument('--check', action='store_true',
                        help='change nothing; exit 1 if a file would change')
    parser.add_argument('--no-report', action='store_true',
                        help='do not run the linters afterwards')
    args = parser.parse_args(argv)
    missing = [p for p in args.paths if not os.path.exists(p)]
    if missing:
        parser.error(f'no such file or directory: {", ".join(missing)}')
    files = list(iter_python_files(args.paths))
    changed = fix_files(files, args.check)
    verb = 'would change' if args.check else 'changed'
    print(f'{len(files)} files checked, {verb} {len(changed)}:')
    for path in changed:
        print(f'  {path}')
    if args.check:
        return 1 if changed else 0
    if args.no_report:
        return 0
    findings = run_linters(args.paths)
    if findings is None:
        print('ament_flake8 / ament_pep257 not installed: no report')
        return 0
    imports = {}
    for _, path, line, _, code, message in findings:
        if code in ('I100', 'I101', 'I201'):
            imports.setdefault(path, []).append((code, line, message))
    for path, items in sorted(imports.items()):
        source = Path(path).read_text(encoding='utf-8')
        fixed = fix_import_names(source, [(ln, msg) for code, ln, msg in items
                                          if code == 'I101'])
        if any(code != 'I101' for code, _, _ in items):
            fixed = fix_import_order(fixed)
        if fixed != source:
            write_atomically(Path(path), fixed)
            print(f'  {path} (imports reordered)')
    if imports:
        findings = run_linters(args.paths)
    print_report(findings)
    return 1 if findings else 0


if __name__ == '__main__':
    sys.exit(main())
