"""register_policy and make_policy: a registration that cannot work is a ConfigurationError."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from lapctl.errors import ConfigurationError
from lapctl.policies import available_policies, make_policy, register_policy
from lapctl.policies import base as registry
from lapctl.policies.random_policy import RandomPolicy


@pytest.fixture(autouse=True)
def _clean_registry() -> Iterator[None]:
    saved = dict(registry._REGISTRY)
    yield
    registry._REGISTRY.clear()
    registry._REGISTRY.update(saved)


def test_a_lazy_string_and_a_callable_both_build_the_policy() -> None:
    register_policy("mine", "lapctl.policies.random_policy:RandomPolicy")
    assert "mine" in available_policies()
    assert isinstance(make_policy("mine", n_actions=7, seed=0), RandomPolicy)
    register_policy("mine2", RandomPolicy)
    assert isinstance(make_policy("mine2"), RandomPolicy)


@pytest.mark.parametrize(
    "factory",
    ["my_package.controllers", "a:b:c", ":MyPolicy", "my_package.controllers:", ""],
)
def test_a_malformed_factory_string_is_refused_and_not_kept(factory: str) -> None:
    with pytest.raises(ConfigurationError, match="must be 'module:attribute'"):
        register_policy("mine", factory)
    assert "mine" not in available_policies()


def test_a_factory_that_is_neither_string_nor_callable_is_refused() -> None:
    with pytest.raises(ConfigurationError, match="must be a callable or a 'module:attribute'"):
        register_policy("mine", 42)  # type: ignore[arg-type]
    assert "mine" not in available_policies()


def test_a_missing_module_is_a_configuration_error_naming_it() -> None:
    register_policy("mine", "lapctl_no_such_package.controllers:MyPolicy")
    with pytest.raises(
        ConfigurationError,
        match=r"policy 'mine': cannot import module 'lapctl_no_such_package\.controllers'",
    ):
        make_policy("mine")


def test_a_missing_attribute_is_a_configuration_error_naming_it() -> None:
    register_policy("mine", "lapctl.policies.random_policy:NoSuchPolicy")
    with pytest.raises(
        ConfigurationError,
        match=r"module 'lapctl\.policies\.random_policy' has no attribute 'NoSuchPolicy'",
    ):
        make_policy("mine")


def test_an_attribute_that_is_not_callable_is_a_configuration_error() -> None:
    register_policy("mine", "lapctl.policies.base:__all__")
    with pytest.raises(ConfigurationError, match="is a list, not a callable"):
        make_policy("mine")


def test_a_missing_dependency_inside_the_module_still_propagates(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the module exists but imports something absent: that is not the registration's fault
    pkg = tmp_path / "lapctl_test_pkg_dep"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "ctl.py").write_text("import lapctl_absent_dependency_xyz\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    register_policy("mine", "lapctl_test_pkg_dep.ctl:MyPolicy")
    with pytest.raises(ModuleNotFoundError, match="lapctl_absent_dependency_xyz"):
        make_policy("mine")


@pytest.mark.parametrize("name", ["ibvs", "ibvs-discrete", "ibvs-gated", "autocamera"])
def test_every_policy_checks_its_seed_even_when_unused(name: str) -> None:
    # the deterministic policies took reset(seed=1.5) or reset(seed="x") silently
    policy = make_policy(name)
    for seed in (1.5, "1", -1, True):
        with pytest.raises(ConfigurationError, match="seed must be"):
            policy.reset(seed=seed)
    policy.reset(seed=3)
    policy.reset()
