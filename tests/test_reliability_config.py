"""The config loader under fuzzing (hypothesis): every bad document is a ConfigError that
names the file and the key, never a traceback of another kind; good mutations load."""
import dataclasses
import re

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edge_app.config import Config, ConfigError, config_from_dict, config_to_dict, load_config

DEFAULTS = config_to_dict(Config())


def _leaf_paths(d, prefix=()):
    for k, v in d.items():
        if isinstance(v, dict) and v and dataclasses.is_dataclass(_section_at(prefix + (k,))):
            yield from _leaf_paths(v, prefix + (k,))
        else:
            yield prefix + (k,)


def _section_at(path):
    obj = Config()
    for k in path:
        obj = getattr(obj, k)
    return obj


LEAVES = sorted(_leaf_paths(DEFAULTS))
SECTIONS = sorted({p[:i] for p in LEAVES for i in range(1, len(p))})

junk = st.recursive(
    st.none() | st.booleans() | st.integers(-10**12, 10**12) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8) | st.integers(), inner,
                                                                max_size=4),
    max_leaves=8)


def _set(doc, path, value):
    d = doc
    for k in path[:-1]:
        d = d.setdefault(k, {})
        if not isinstance(d, dict):
            return doc
    d[path[-1]] = value
    return doc


def _must_be_clean(doc, origin="<fuzz>"):
    """Loads, or raises a ConfigError whose message starts with the origin and names a key."""
    try:
        return config_from_dict(doc, origin)
    except ConfigError as e:
        msg = str(e)
        assert msg.startswith(origin + ": "), msg
        return msg


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(LEAVES), value=junk)
def test_any_value_at_any_key_loads_or_names_that_key(path, value):
    res = _must_be_clean(_set({}, path, value))
    if isinstance(res, str):
        key = ".".join(path)
        # the error names the key it is about (or, for a cross-field check, its section)
        assert key in res or ".".join(path[:-1]) in res, (key, res)


@settings(max_examples=150, deadline=None)
@given(path=st.sampled_from(SECTIONS + [()]), key=st.text(min_size=1, max_size=10), value=junk)
def test_unknown_keys_are_named(path, key, value):
    section = _section_at(path)
    if key in {f.name for f in dataclasses.fields(section)}:
        return
    doc = _set({}, path + (key,), value) if path else {key: value}
    res = _must_be_clean(doc)
    assert isinstance(res, str) and "unknown key" in res and key in res


@settings(max_examples=100, deadline=None)
@given(path=st.sampled_from(SECTIONS), value=junk.filter(lambda v: not isinstance(v, dict) and v is not None))
def test_a_section_that_is_not_a_mapping_is_named(path, value):
    res = _must_be_clean(_set({}, path, value))
    assert isinstance(res, str) and ".".join(path) in res and "expected a mapping" in res


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=200))
def test_any_yaml_text_is_a_config_or_a_config_error(tmp_path, text):
    p = tmp_path / "fuzz.yaml"
    p.write_text(text)
    try:
        load_config(p)
    except ConfigError as e:
        assert str(e).startswith(str(p)), str(e)


@settings(max_examples=60, deadline=None)
@given(path=st.sampled_from(LEAVES))
def test_the_default_value_written_back_loads(path):
    value = DEFAULTS
    for k in path:
        value = value[k]
    cfg = config_from_dict(yaml.safe_load(yaml.safe_dump(_set({}, path, value))))
    assert config_to_dict(cfg) == DEFAULTS


def test_fuzzer_covers_the_whole_tree():
    assert len(LEAVES) > 100 and ("tracking", "sort", "max_age") in LEAVES
    assert re.match(r"<fuzz>: tracking\.sort\.max_age: ", _must_be_clean({"tracking": {"sort": {"max_age": "x"}}}))
