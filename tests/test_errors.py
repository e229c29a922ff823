import pytest

from lapctl import errors


def test_every_error_is_a_lapctl_error():
    for name in errors.__all__:
        cls = getattr(errors, name)
        assert issubclass(cls, errors.LapctlError)


def test_missing_dependency_names_the_extra():
    err = errors.MissingDependencyError("ray", "ray")
    assert "pip install 'lapctl[ray]'" in str(err)
    assert isinstance(err, ImportError)
    with pytest.raises(errors.LapctlError):
        raise err
