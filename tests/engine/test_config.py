"""Config loading, overrides and their validation errors."""
import pytest

from geomap.engine.config import NoiseConfig, TrainConfig, load_config, parse_override


class TestParseOverride:
    def test_values_are_yaml(self):
        assert parse_override("train.lr=3e-4") == ("train.lr", 3e-4)
        assert parse_override("train.steps=12") == ("train.steps", 12)
        assert parse_override("train.amp=false") == ("train.amp", False)
        assert parse_override("data.input_size=[64, 32]") == ("data.input_size", [64, 32])
        assert parse_override("name=abc") == ("name", "abc")
        assert parse_override("data.av2_log=null") == ("data.av2_log", None)

    @pytest.mark.parametrize("bad", ["train.lr", "=3", "train..lr=1", ".lr=1"])
    def test_exception(self, bad):
        with pytest.raises(ValueError, match="--set"):
            parse_override(bad)


class TestTrainConfig:
    def test_defaults_and_overrides(self):
        cfg = TrainConfig.from_dict({"train": {"steps": 7}, "data": {"noise": {"dropout": 0.5}}},
                                    ["train.lr=1e-3", "data.input_size=[64, 32]", "train.recipe=maptr"])
        assert cfg.train.steps == 7 and cfg.train.lr == 1e-3 and cfg.train.recipe == "maptr"
        assert cfg.data.input_size == (64, 32) and isinstance(cfg.data.noise, NoiseConfig)
        assert cfg.data.noise.dropout == 0.5 and cfg.data.noise.jitter_m == NoiseConfig().jitter_m
        assert cfg.canvas().size == (64, 32)

    def test_round_trip(self):
        cfg = TrainConfig.from_dict({}, ["train.steps=3", "data.x_range=[-10, 10]"])
        again = TrainConfig.from_dict(cfg.to_dict())
        assert again == cfg
        assert again.data.x_range == (-10.0, 10.0)

    def test_int_promoted_to_float_not_reverse(self):
        assert TrainConfig.from_dict({}, ["train.lr=1"]).train.lr == 1.0
        with pytest.raises(TypeError, match=r"train.steps: expected an int, got float 1.5"):
            TrainConfig.from_dict({}, ["train.steps=1.5"])

    @pytest.mark.parametrize("override, exc, msg", [
        ("train.stepz=3", ValueError, r"train.stepz: unknown key; valid keys of 'train': \[.*'steps'"),
        ("trian.steps=3", ValueError, r"trian: unknown key; valid keys of 'config'"),
        ("train.steps=many", TypeError, r"train.steps: expected an int, got str 'many'"),
        ("train.amp=1", TypeError, r"train.amp: expected a bool \(true/false\), got int 1"),
        ("train.recipe=detr", ValueError, r"train.recipe: expected one of \['maptr', 'mapvr'\], got 'detr'"),
        ("data.input_size=[64]", TypeError, r"data.input_size: expected a list of 2 values"),
        ("data.input_size=[64, x]", TypeError, r"data.input_size\[1\]: expected an int"),
        ("train.steps=0", ValueError, r"train.steps: expected an integer > 0, got 0"),
        ("train.lr=-1", ValueError, r"train.lr: expected a value > 0, got -1"),
        ("data.noise.dropout=1.5", ValueError, r"data.noise.dropout: expected a value in \[0, 1\], got 1.5"),
        ("data.noise.blur_px=-1", ValueError, r"data.noise.blur_px: expected a value >= 0"),
        ("eval.metrics=[iou]", ValueError, r"eval.metrics: expected a non-empty list"),
        ("data.source=av2", ValueError, r"data.av2_log: required"),
        ("data.source=json", ValueError, r"data.train_json: required when data.source is 'json'"),
        ("data.val_source=json", ValueError, r"data.val_json: required when data.val_source is 'json'"),
        ("data.source=kitti", ValueError, r"data.source: expected one of \['synthetic', 'av2', 'json', 'nuscenes'"),
        ("data.source=nuscenes", ValueError, r"data.dataroot: required"),
        ("device=tpu", ValueError, r"device: expected 'auto', 'cpu' or 'cuda"),
        ("data.x_range=[5, -5]", ValueError, r"data.x_range: expected \(min, max\) with min < max"),
        ("train.steps.x=1", TypeError, r"train.steps: expected an int, got dict"),
        ("model.preset=huge", ValueError, r"model.preset: expected one of \['tiny', 'maptr_tiny'\]"),
    ])
    def test_exception(self, override, exc, msg):
        with pytest.raises(exc, match=msg):
            TrainConfig.from_dict({}, [override])

    def test_section_must_be_mapping(self):
        with pytest.raises(TypeError, match="train: expected a mapping, got int 3"):
            TrainConfig.from_dict({"train": 3})
        with pytest.raises(TypeError, match="config: expected a mapping at the top level"):
            TrainConfig.from_dict([1, 2])


class TestLoadConfig:
    def test_shipped_configs_load(self):
        from pathlib import Path

        root = Path(__file__).resolve().parents[2] / "configs"
        names = sorted(p.stem for p in root.glob("*.yaml"))
        assert {"quick_cpu", "cpu_bench", "maptr_tiny_gpu"} <= set(names)
        for name in names:
            cfg = load_config(root / f"{name}.yaml")
            assert cfg.name == name

    def test_exception(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="config: no such file"):
            load_config(tmp_path / "nope.yaml")
        bad = tmp_path / "bad.yaml"
        bad.write_text("train: [1, 2\n")
        with pytest.raises(ValueError, match="invalid YAML"):
            load_config(bad)
        p = tmp_path / "c.yaml"
        p.write_text("train:\n  steps: 4\n")
        assert load_config(p, ["train.steps=9"]).train.steps == 9


class TestModelSection:
    def test_overrides_typed_by_preset(self):
        from geomap.model import ModelConfig

        cfg = TrainConfig.from_dict({"model": {"preset": "tiny", "embed_dims": 32}}, ["model.num_queries=10"])
        m = cfg.model_config()
        assert isinstance(m, ModelConfig)
        assert m.embed_dims == 32 and m.num_queries == 10 and m.input == "bev"
        assert TrainConfig.from_dict({}, ["data.input=camera"]).model_config().input == "camera"
        assert TrainConfig.from_dict({}, ["data.x_range=[-10, 10]"]).model_config().x_range == (-10.0, 10.0)

    @pytest.mark.parametrize("override, exc, msg", [
        ("model.embed_dimz=3", ValueError, r"model.embed_dimz: unknown key; valid keys of 'model'"),
        ("model.embed_dims=wide", TypeError, r"model.embed_dims: expected an int, got str"),
        ("model.input=camera", ValueError, r"model.input: 'camera' does not match data.input='raster'"),
        ("model.x_range=[-1, 1]", ValueError, r"model.x_range: .* does not match data.x_range"),
    ])
    def test_exception(self, override, exc, msg):
        with pytest.raises(exc, match=msg):
            TrainConfig.from_dict({}, [override]).model_config()


class TestClasses:
    def test_extended_table_sets_num_classes(self):
        cfg = TrainConfig.from_dict({"classes": {0: ["divider", "line"], 1: ["ped_crossing", "polygon"],
                                                 2: ["boundary", "line"], 3: ["stop_line", "line"]}})
        assert cfg.class_table().name(3) == "stop_line"
        assert cfg.model_config().num_classes == 4
        assert TrainConfig.from_dict(cfg.to_dict()).class_table() == cfg.class_table()
        assert TrainConfig.from_dict({}).model_config().num_classes == 3

    def test_exception(self):
        with pytest.raises(ValueError, match="classes: entries\\[0\\]: geometry must be 'line' or 'polygon'"):
            TrainConfig.from_dict({"classes": {0: ["divider", "curve"]}})
        with pytest.raises(ValueError, match="model.num_classes: 5 does not match the 3 classes"):
            TrainConfig.from_dict({}, ["model.num_classes=5"]).model_config()
