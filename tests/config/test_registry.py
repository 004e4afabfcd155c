import pytest

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import MODELS, Registry, load_all


def test_register_get_list():
    reg = Registry("widget")

    @reg.register("b")
    class B: ...

    @reg.register("a")
    def a(): ...

    assert reg.get("b") is B and reg.get("a") is a
    assert reg.list() == ["a", "b"]
    assert reg.list("a*") == ["a"]
    assert "a" in reg and "c" not in reg


def test_unknown_name_lists_available():
    reg = Registry("widget")
    reg.register("alpha")(object)
    reg.register("beta")(int)
    with pytest.raises(AnomalyzooError, match=r"unknown widget 'foo'; available: alpha, beta"):
        reg.get("foo")


def test_double_registration_is_an_error():
    reg = Registry("widget")
    reg.register("x")(int)
    with pytest.raises(AnomalyzooError, match="already registered"):
        reg.register("x")(float)


def test_plugins_directory_is_discovered():
    load_all()
    assert "tiny_ae" in MODELS  # from plugins/tiny_ae.py
