"""The plugin registry: registration rules, ConfigStore nodes, ``create`` and discovery."""

from __future__ import annotations

import importlib
import os
import pickle
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fixtures.sandbox import DROPIN, EP_DIST, registry_sandbox
from omegaconf import OmegaConf
from omegaconf.errors import ValidationError

from tocd_bench.contract import ChannelOutput, Codec, Decoded, Payload, PluginConfig, registry


@pytest.fixture
def sandbox(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # no ./tocd_plugins of the developer's checkout
    monkeypatch.delenv(registry.PATH_ENV, raising=False)
    with registry_sandbox() as state:
        yield state


@dataclass
class QualityConfig(PluginConfig):
    quality: int = 75  # [0, 100]


class _Passthrough(Codec):
    def encode(self, image: np.ndarray) -> Payload:
        return Payload(data=image.tobytes(), meta={"shape": image.shape})

    def decode(self, payload: Payload, csi: ChannelOutput | None) -> Decoded:
        return Decoded(image=np.frombuffer(payload.data, np.uint8).reshape(payload.meta["shape"]))


def _register_quality_codec(name: str) -> type[Codec]:
    @registry.register_codec(name, config=QualityConfig)
    class QualityCodec(_Passthrough):
        """Test codec with one typed field."""

    return QualityCodec


def test_builtins_are_registered_from_the_package(sandbox):
    raw = registry.get("codec", "raw")
    ideal = registry.get("channel", "ideal")
    assert raw.source == ideal.source == "built-in"
    assert raw.module == "tocd_bench_plugins.codecs.raw"
    assert raw.status == "ok" and raw.summary


def test_a_name_defined_twice_is_used_by_nobody(sandbox):
    _register_quality_codec("tocd_test_dup")

    @registry.register_codec("tocd_test_dup", config=QualityConfig)
    class Other(_Passthrough):
        pass

    with pytest.raises(registry.PluginError, match="'tocd_test_dup' is defined twice: in "
                                                   f"{__name__} .* and in {__name__}"):
        registry.create("codec", "tocd_test_dup")
    (row,) = [p for p in registry.list_plugins("codec") if p.name == "tocd_test_dup"]
    assert row.status == "broken" and "defined twice" in row.error


def test_reimport_is_idempotent(sandbox):
    module = importlib.import_module("tocd_bench_plugins.codecs.raw")
    # the sandbox restores the registry and the config store, not the module's classes:
    # put those back too, or later sweeps pickle a config class the workers do not have
    classes = dict(vars(module))
    before = registry.list_plugins(include_broken=False)
    try:
        importlib.reload(module)  # re-runs @register_codec with a new class object
        after = registry.list_plugins(include_broken=False)
        assert [(p.kind, p.name) for p in after] == [(p.kind, p.name) for p in before]
        assert registry.get("codec", "raw").cls is module.RawCodec
        assert "tocd_bench_plugins.codecs.raw" not in registry.modules_without_plugins()
    finally:
        vars(module).update(classes)


def test_config_must_subclass_plugin_config(sandbox):
    @dataclass
    class Loose:
        quality: int = 3

    with pytest.raises(registry.PluginError, match="PluginConfig"):
        registry.register_codec("tocd_test_loose", config=Loose)(_Passthrough)


def test_plugin_must_subclass_its_kind(sandbox):
    with pytest.raises(registry.PluginError, match="must subclass tocd_bench.Channel"):
        registry.register_channel("tocd_test_wrong_kind", config=QualityConfig)(_Passthrough)


def test_unknown_kind_raises(sandbox):
    with pytest.raises(registry.PluginError, match="unknown plugin kind 'codecs'"):
        registry.register("codecs", "x", QualityConfig)
    with pytest.raises(registry.PluginError, match="world, codec, channel, agent"):
        registry.list_plugins("codecs")


def test_config_store_node_under_its_group_with_name(sandbox):
    from hydra.core.config_store import ConfigStore

    _register_quality_codec("tocd_test_store")
    node = ConfigStore.instance().load("codec/tocd_test_store.yaml").node
    assert node.name == "tocd_test_store"
    assert node.quality == 75
    assert ConfigStore.instance().load("codec/raw.yaml").node.name == "raw"


def test_create_from_string_dataclass_and_dictconfig(sandbox):
    cls = _register_quality_codec("tocd_test_create")
    by_name = registry.create("codec", "tocd_test_create")
    assert type(by_name) is cls and by_name.cfg == QualityConfig(name="tocd_test_create")

    by_dataclass = registry.create("codec", QualityConfig(name="tocd_test_create", quality=10))
    assert type(by_dataclass) is cls and by_dataclass.cfg.quality == 10

    node = OmegaConf.create({"name": "tocd_test_create", "quality": 30})
    by_dictconfig = registry.create("codec", node)
    assert type(by_dictconfig) is cls
    assert isinstance(by_dictconfig.cfg, QualityConfig) and by_dictconfig.cfg.quality == 30


def test_create_checks_dictconfig_types(sandbox):
    _register_quality_codec("tocd_test_types")
    with pytest.raises(ValidationError, match="quality"):
        registry.create("codec", OmegaConf.create({"name": "tocd_test_types", "quality": "hi"}))


def test_unknown_name_lists_available_and_suggests(sandbox):
    with pytest.raises(registry.PluginError) as err:
        registry.create("codec", "rwa")
    message = str(err.value)
    assert "unknown codec 'rwa'" in message
    assert "did you mean 'raw'?" in message
    assert "available:" in message and "raw" in message.split("available:")[1]
    assert "\n" not in message


def test_dropin_folder_modules_are_real_top_level_modules(sandbox):
    registry.discover([DROPIN])
    info = registry.get("codec", "tocd_fixture_ok")
    assert info.source == f"folder {DROPIN}"
    assert info.module == "tocd_fixture_ok"
    assert sys.modules["tocd_fixture_ok"].__file__ == str(DROPIN / "codecs" / "tocd_fixture_ok.py")
    # What joblib workers do with a plugin class: pickle by reference, import by name.
    assert pickle.loads(pickle.dumps(info.cls)) is info.cls
    assert [f["name"] for f in info.fields()] == ["gain"]


def test_broken_dropin_is_listed_not_raised(sandbox):
    registry.discover([DROPIN])
    broken = [p for p in registry.list_plugins("codec") if p.status == "broken"]
    assert [p.name for p in broken] == ["tocd_fixture_broken"]
    assert "ModuleNotFoundError" in broken[0].error
    assert registry.get("codec", "tocd_fixture_ok").status == "ok"
    with pytest.raises(registry.PluginError, match="failed to import"):
        registry.get("codec", "tocd_fixture_broken")


def test_module_without_plugin_is_reported(sandbox):
    registry.discover([DROPIN])
    assert "tocd_fixture_empty" in registry.modules_without_plugins()


def test_plugin_path_environment_variable(sandbox, monkeypatch, tmp_path):
    monkeypatch.setenv(registry.PATH_ENV, os.pathsep.join([str(tmp_path / "missing"), str(DROPIN)]))
    registry.discover()
    assert registry.get("codec", "tocd_fixture_ok").source == f"folder {DROPIN}"
    missing = [p for p in registry.list_plugins() if p.name == "missing"]
    assert missing and missing[0].status == "broken"


def test_builtin_folder_given_as_dropin_is_not_loaded_twice(sandbox):
    package = importlib.import_module("tocd_bench_plugins.codecs")
    registry.discover([package.__path__[0]])
    assert "raw" not in sys.modules
    assert all(p.status == "ok" for p in registry.list_plugins("codec"))


def test_entry_point_distribution_is_discovered(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    with registry_sandbox(rescan_entry_points=True):
        monkeypatch.syspath_prepend(str(EP_DIST))
        registry.discover()
        info = registry.get("codec", "tocd_ep_codec")
        assert info.source == "entry point tocd-ep-fixture"
        assert info.module == "tocd_ep_fixture.codec"
        assert sys.modules[info.module].__file__ == str(EP_DIST / "tocd_ep_fixture" / "codec.py")
        codec = registry.create("codec", OmegaConf.create({"name": "tocd_ep_codec", "level": 2}))
        assert codec.cfg.level == 2.0


def test_a_plugin_without_a_version_is_versioned_by_its_source(tmp_path) -> None:
    """No ``__version__``: the version is a hash of the module's source, so an edited
    plugin is another version (a resumed job refuses its old episodes)."""
    import hashlib

    from tocd_bench.contract.base import source_version

    raw = registry.create("codec", "raw")
    module = sys.modules[type(raw).__module__]
    assert not hasattr(module, "__version__")
    digest = hashlib.sha256(Path(module.__file__).read_bytes()).hexdigest()[:12]
    assert raw.version() == f"src-{digest}"
    edited = tmp_path / "plugin.py"
    edited.write_text("x = 1\n")
    before = source_version(str(edited))
    edited.write_text("x = 2\n")
    assert source_version(str(edited)) != before and before.startswith("src-")
    assert registry.create("agent", "tgcp").version().startswith("4+")  # its own __version__


def test_an_unknown_name_lists_the_modules_that_did_not_load(sandbox, tmp_path) -> None:
    """A plugin in a file with a syntax error, or in a folder that is not there, is not
    silently missing: "unknown codec X" names each broken module (file:line, error) and
    each missing folder of that kind."""
    folder = tmp_path / "mine"
    (folder / "codecs").mkdir(parents=True)
    bad = folder / "codecs" / "tocd_fixture_syntax.py"
    bad.write_text("from tocd_bench.contract import register_codec\n\ndef broken(:\n")
    registry.discover([folder, tmp_path / "nowhere"])
    with pytest.raises(registry.PluginError) as err:
        registry.get("codec", "fancy")
    message = str(err.value)
    assert message.startswith("unknown codec 'fancy'") and "\n" not in message
    assert f"{bad}:3 (SyntaxError" in message
    assert f"{tmp_path / 'nowhere'} (NotADirectoryError" in message
    listed = {(p.name, p.status) for p in registry.list_plugins("codec")}
    assert ("tocd_fixture_syntax", "broken") in listed
