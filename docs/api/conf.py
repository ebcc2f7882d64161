"""Sphinx configuration of the API reference (built by ``tests/test_api_docs.py``)."""

project = "mpcbench"
extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon"]
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
napoleon_numpy_docstring = True
napoleon_google_docstring = False
# docstrings cite modules and classes across the project; unresolved cross-references
# are not errors (nitpicky off), broken markup is
nitpicky = False
html_theme = "alabaster"
exclude_patterns = ["_build"]
