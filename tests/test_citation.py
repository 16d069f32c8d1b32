"""The project's license and citation: LICENSE is the MIT license pyproject names, CITATION.cff
has every field the Citation File Format 1.2.0 schema requires, and the README and the docs
credit the paper by its title."""

from __future__ import annotations

import re

import helpers
import pytest
import yaml

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

PAPER = ("Composition of Feature Space and State Space Dynamics Models for Model-based "
         "Reinforcement Learning")


def project(key: str) -> str:
    """A line ``key = value`` of pyproject.toml's [project] table: its value as written."""
    table = (helpers.ROOT / "pyproject.toml").read_text().split("[project]\n", 1)[1]
    table = table.split("\n[", 1)[0]
    (value,) = re.findall(rf"^{re.escape(key)} = (.+)$", table, flags=re.MULTILINE)
    return value


def test_the_license_is_the_mit_license_pyproject_names():
    assert project("license") == '"MIT"' and project("license-files") == '["LICENSE"]'
    text = (helpers.ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n\nCopyright (c) ")
    assert "Permission is hereby granted, free of charge, to any person obtaining a copy" in text
    assert 'THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND' in text


def test_the_citation_file_has_what_the_schema_requires():
    cff = yaml.safe_load((helpers.ROOT / "CITATION.cff").read_text())
    # the schema's required keys, and each author a person (family-names) or an entity (name)
    assert {"cff-version", "message", "title", "authors"} <= set(cff)
    assert cff["cff-version"] == "1.2.0" and cff["type"] in ("software", "dataset")
    assert cff["authors"] and all("name" in a or "family-names" in a for a in cff["authors"])
    assert cff["license"] == "MIT"
    assert f'"{cff["version"]}"' == project("version")
    assert PAPER in " ".join(cff["message"].split())


def test_the_readme_and_the_docs_credit_the_paper_by_its_title():
    for page in (helpers.ROOT / "README.md", helpers.ROOT / "docs" / "usage.md",
                 helpers.ROOT / "docs" / "analysis.md"):
        assert PAPER in " ".join(page.read_text().split()), page.name
    assert len((helpers.ROOT / "README.md").read_text().splitlines()) < 400
