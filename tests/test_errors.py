import pytest

from lapctl import errors


def test_every_error_is_a_lapctl_error_and_every_warning_a_lapctl_warning():
    for name in errors.__all__:
        cls = getattr(errors, name)
        if issubclass(cls, Warning):
            assert issubclass(cls, errors.LapctlWarning) and not issubclass(cls, errors.LapctlError)
        else:
            assert issubclass(cls, errors.LapctlError)


def test_missing_dependency_names_the_extra():
    err = errors.MissingDependencyError("ray", "ray")
    assert "pip install 'lapctl[ray]'" in str(err)
    assert isinstance(err, ImportError)
    with pytest.raises(errors.LapctlError):
        raise err
