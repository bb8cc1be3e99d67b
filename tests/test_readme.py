"""The README documents the wire format and the keys exactly as the code defines them, so a
client written from the README alone decodes what the services send."""

import re
from pathlib import Path

from fastslam.net import keys
from fastslam.net.wire import NESTED, SCHEMAS

README = (Path(__file__).parents[1] / "README.md").read_text()


def documented_fields(kind: str) -> list[str]:
    section = re.search(rf"^#### `{kind}`.*?\n(.*?)(?=^#### |^## )", README, re.S | re.M)
    assert section, f"no README section for message {kind!r}"
    return re.findall(r"^\| `(\w+)` \|", section.group(1), re.M)


def test_every_message_type_lists_exactly_its_fields():
    for kind, schema in SCHEMAS.items():
        want = list(schema.fields)
        if kind in NESTED:
            want.append(NESTED[kind][0])
        assert documented_fields(kind) == want, kind


def test_every_key_is_in_the_key_table():
    table = README.split("## Key expressions", 1)[1].split("\n## ", 1)[0]
    for key in (
        keys.session("R"),
        keys.frame("R"),
        keys.pose("R"),
        keys.map_("R"),
        keys.mapper_start("R"),
        keys.mapper_record("R"),
        keys.mapper_slices("R"),
    ):
        assert f"`{key.replace('/R/', '/<robot>/')}`" in table, key
    assert "`fastslam/workers/<id>/job`" in table
    assert "`fastslam/workers/<id>`" in table
    assert "`fastslam/services/<kind>/<id>`" in table


def test_readme_is_rendered_from_its_template_and_the_code():
    """Options, keys and message tables come from the code: regenerate with
    `.venv/bin/python tools/readme/gen.py README.md` after changing them."""
    import importlib.util

    path = Path(__file__).parents[1] / "tools" / "readme" / "gen.py"
    spec = importlib.util.spec_from_file_location("readme_gen", path)
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    template = (path.parent / "README.tmpl").read_text()
    assert gen.render(template) == README
