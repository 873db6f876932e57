"""Every relative link and anchor in README.md and docs/*.md points at something that exists."""
import re

import pytest

from harness import REPO_ROOT

PAGES = [REPO_ROOT / 'README.md', *sorted((REPO_ROOT / 'docs').glob('*.md')),
         REPO_ROOT / 'tools' / 'LINT.md']
LINK = re.compile(r'\]\(([^)\s]+)\)')


def _anchors(text):
    """Return the GitHub anchors of a page: heading slugs and explicit <a id=...>."""
    anchors = set(re.findall(r'<a id="([^"]+)"', text))
    for heading in re.findall(r'(?m)^#+ (.+)$', text):
        slug = re.sub(r'[^\w\- ]', '', heading.strip().lower()).replace(' ', '-')
        anchors.add(slug)
    return anchors


@pytest.mark.parametrize('page', PAGES, ids=lambda p: str(p.relative_to(REPO_ROOT)))
def test_relative_links_resolve(page):
    text = page.read_text()
    broken = []
    for target in LINK.findall(text):
        if re.match(r'^[a-z]+:', target):
            continue  # http(s), mailto: not checked here
        path, _, anchor = target.partition('#')
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(target)
        elif anchor and dest.suffix == '.md' and anchor not in _anchors(dest.read_text()):
            broken.append(target)
    assert not broken, f'{page.name}: broken links {broken}'


def test_readme_keeps_the_two_commands_first_and_the_features_block():
    text = (REPO_ROOT / 'README.md').read_text()
    first_section = text.index('\n## ')
    assert text.index('make demo') > first_section
    assert text.index('## Quick start') == first_section + 1
    assert '<!-- FEATURES' in text and '<!-- /FEATURES -->' in text
    assert len(text) < 20_000, 'depth belongs in docs/'
