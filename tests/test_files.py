"""coplay.core.files: one way to read a file a user named, and one kind of error (CoplayError) that names it."""

import json
import os
import pickle

import pytest

from coplay.core.errors import ConfigError, CoplayError, FileError, OutputExistsError
from coplay.core.files import error_detail, read_file, read_text


class Mine(FileError):
    pass


def test_every_way_a_file_cannot_be_used_names_the_file(tmp_path):
    (tmp_path / "empty.json").write_bytes(b"")
    (tmp_path / "bad.json").write_text("{ half")
    (tmp_path / "binary.json").write_bytes(bytes(range(128, 256)))
    (tmp_path / "nul.json").write_text("{}\x00")
    (tmp_path / "plain").write_text("a file")
    cases = {
        "absent.json": "absent.json: no such settings file",
        ".": ": a folder, not a settings file",
        "empty.json": "empty.json: empty, not a settings file",
        "bad.json": r"bad.json: not valid JSON \(Expecting property name",
        "binary.json": r"binary.json: not a text file \(byte 0 is not UTF-8\), so not a settings file",
        "nul.json": "nul.json: not a text file .*NUL",
        "plain/inside.json": r"inside.json: no such settings file \(.*plain is a file, not a folder\)",
    }
    for name, message in cases.items():
        with pytest.raises(Mine, match=message):
            read_text(tmp_path / name, "settings file", json.loads, corrupt=(json.JSONDecodeError,),
                      problem="not valid JSON", error=Mine)  # fmt: skip
    assert read_text(tmp_path / "plain", "note", str) == "a file"


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root reads any file")
def test_an_unreadable_file_says_so(tmp_path):
    secret = tmp_path / "secret.toml"
    secret.write_text("a = 1")
    secret.chmod(0)
    with pytest.raises(FileError, match="secret.toml: cannot be read \\(permission denied\\)"):
        read_file(secret, "protocol", bytes)


def test_the_parser_s_own_coplay_error_passes_and_other_errors_stay_bugs(tmp_path):
    path = tmp_path / "x.bin"
    path.write_bytes(b"data")

    def refuses(data):
        raise ConfigError(f"{path}: the parser's own words")

    with pytest.raises(ConfigError, match="the parser's own words"):
        read_file(path, "thing", refuses)

    def broken(data):
        raise KeyError("a bug")

    with pytest.raises(KeyError):  # not listed as corrupt: a bug, with its traceback
        read_file(path, "thing", broken, corrupt=(ValueError,))


TORCH_ADVICE = (
    "Weights only load failed. This file can still be loaded, to do so you have two options, do those steps only "
    "if you trust the source of the checkpoint. \n\t(1) In PyTorch 2.6, we changed the default value of the "
    "`weights_only` argument in `torch.load` from `False` to `True`. Re-running `torch.load` with `weights_only` "
    "set to `False` will likely succeed, but it can result in arbitrary code execution.\n\t(2) Alternatively, to "
    "load with `weights_only=True` please check the recommended steps in the following error message.\n\t"
    "WeightsUnpickler error: Unsupported global: GLOBAL argparse.Namespace was not an allowed global by default. "
    "Please use `torch.serialization.add_safe_globals([argparse.Namespace])` to allowlist this global if you trust "
    "this class/function.\n\nCheck the documentation of torch.load to learn more about types accepted by default "
    "with weights_only https://pytorch.org/docs/stable/generated/torch.load.html."
)


def test_a_detail_is_one_sentence_and_never_advice_to_load_less_safely():
    detail = error_detail(pickle.UnpicklingError(TORCH_ADVICE))
    assert detail == "Unsupported global: GLOBAL argparse.Namespace was not an allowed global by default."
    garbled = "Weights only load failed. Re-running with weights_only=False will succeed.\nWeightsUnpickler error: \n\n"
    assert "weights_only" not in error_detail(pickle.UnpicklingError(garbled + "Unsupported operand 53\n\nCheck it."))
    assert error_detail(pickle.UnpicklingError(garbled + "Re-run with `weights_only=False`.")) == ""
    assert error_detail(EOFError()) == "it ends early"
    assert len(error_detail(ValueError("x" * 500))) == 200
    assert error_detail(ValueError("first line.\nsecond line")) == "first line."


def test_coplay_s_errors_are_coplay_errors_and_keep_their_builtin_base():
    from coplay.analysis.study_config import StudyConfigError
    from coplay.play.recording import RecordingError
    from partners.agent_file import CheckpointError
    from partners.proxy import ProxyFileError
    from trainers.protocol import ProtocolError

    for error in (RecordingError, StudyConfigError, ProxyFileError, CheckpointError, ProtocolError, FileError):
        assert issubclass(error, CoplayError) and issubclass(error, ValueError), error
    assert issubclass(OutputExistsError, CoplayError) and issubclass(OutputExistsError, FileExistsError)
    assert issubclass(ConfigError, ValueError) and not issubclass(CoplayError, ValueError)
