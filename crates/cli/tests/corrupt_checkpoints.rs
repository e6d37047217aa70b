//! Corrupt checkpoints on both paths that read them: loading a model for evaluation
//! (`load_model`) and resuming its training (`resume_trainer`). Each error names the tensor
//! file and, where one tensor is at fault, the tensor.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use edf_cli::checkpoint::{load_model, read_manifest};
use edf_cli::run::{ModelId, PresetName, RunInfo, Stage};
use edf_cli::train::{model_configs, resume_trainer};
use edf_model::Trainer;
use edf_sim::spec::Task;

fn info() -> RunInfo {
    RunInfo {
        task: Task::MugOnHanger,
        preset: PresetName::Cpu,
        seed: 0,
        demos: 1,
        score_steps: 2,
        place_steps: None,
        place_width: None,
        place_scale_augment: None,
        ema: None,
        critic_steps: 1,
        camera: [64, 48],
        lr: 1e-3,
        origins: edf_cli::run::reference_origins(),
        place_origins: None,
        model: Default::default(),
        segmentation: None,
    }
}

const ID: ModelId = ModelId {
    stage: Stage::Pick,
    role: edf_cli::run::Role::Low,
};

fn tensors(dir: &Path) -> (std::path::PathBuf, HashMap<String, Tensor>) {
    let p = dir.join(read_manifest(dir).unwrap().tensors);
    let t = candle_core::safetensors::load(&p, &Device::Cpu).unwrap();
    (p, t)
}

/// Both readers refuse `dir`, each message containing every one of `needles`.
fn both_refuse(dir: &Path, needles: &[&str]) {
    let (m, t) = model_configs(&info(), ID, 1);
    let load = format!(
        "{:#}",
        load_model(dir, Some(&m)).err().expect("load refused")
    );
    let resume = format!(
        "{:#}",
        resume_trainer(dir, &m, &t).err().expect("resume refused")
    );
    for e in [&load, &resume] {
        for n in needles {
            assert!(e.contains(n), "{n:?} not in: {e}");
        }
    }
}

#[test]
fn corrupt_checkpoints_are_refused_naming_the_file_and_the_tensor() {
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("good");
    let (m, t) = model_configs(&info(), ID, 1);
    Trainer::new(&m, t.clone())
        .unwrap()
        .save_checkpoint(&good)
        .unwrap();
    load_model(&good, Some(&m)).expect("the intact checkpoint loads");
    resume_trainer(&good, &m, &t).expect("and resumes");
    let (file, all) = tensors(&good);
    let file_name = file.file_name().unwrap().to_string_lossy().into_owned();
    let param = all
        .keys()
        .filter(|k| k.starts_with("model."))
        .min()
        .unwrap()
        .clone();
    let name = param.strip_prefix("model.").unwrap().to_owned();
    let mut case = 0;
    let mut variant = |edit: &dyn Fn(&mut HashMap<String, Tensor>)| {
        case += 1;
        let dir = tmp.path().join(format!("case{case}"));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::copy(good.join("checkpoint.json"), dir.join("checkpoint.json")).unwrap();
        let mut t = all.clone();
        edit(&mut t);
        candle_core::safetensors::save(&t, dir.join(&file_name)).unwrap();
        dir
    };
    let nan_like = |t: &Tensor| {
        let mut v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        v[0] = f32::NAN;
        Tensor::from_vec(v, t.dims(), &Device::Cpu).unwrap()
    };

    // A parameter with another shape.
    let d = variant(&|t| {
        let n = t[&param].elem_count();
        let column = t[&param].reshape((n, 1)).unwrap();
        t.insert(param.clone(), column);
    });
    both_refuse(&d, &[&file_name, &param, "shape"]);
    // A NaN parameter.
    let d = variant(&|t| {
        let x = nan_like(&t[&param]);
        t.insert(param.clone(), x);
    });
    both_refuse(&d, &[&file_name, &param, "NaN"]);
    // A missing parameter, with an extra tensor in its place (the counts still match).
    let d = variant(&|t| {
        let x = t.remove(&param).unwrap();
        t.insert("model.not_a_layer.weight".into(), x);
    });
    both_refuse(&d, &[&file_name, "model.not_a_layer.weight"]);
    let d = variant(&|t| {
        t.remove(&param);
    });
    both_refuse(&d, &[&file_name, &param, "missing"]);
    // An extra tensor alone.
    let d = variant(&|t| {
        t.insert(
            "extra".into(),
            Tensor::zeros(3, DType::F32, &Device::Cpu).unwrap(),
        );
    });
    both_refuse(&d, &[&file_name, "`extra`"]);
    // A broken optimizer state: resuming is refused, naming the tensor.
    for key in [
        format!("adam.v.{name}"),
        format!("adam.m.{name}"),
        "adam.t".to_owned(),
    ] {
        let d = variant(&|t| {
            t.remove(&key);
        });
        let e = format!("{:#}", resume_trainer(&d, &m, &t).err().unwrap());
        assert!(e.contains(&file_name) && e.contains(&key), "{e}");
        let d = variant(&|t| {
            if key != "adam.t" {
                let x = nan_like(&t[&key]);
                t.insert(key.clone(), x);
            } else {
                t.insert(key.clone(), Tensor::new(&[1.0f32], &Device::Cpu).unwrap());
            }
        });
        let e = format!("{:#}", resume_trainer(&d, &m, &t).err().unwrap());
        assert!(e.contains(&file_name) && e.contains(&key), "{e}");
    }
    // A file truncated to half, and one that is not safetensors at all.
    for bytes in [
        std::fs::read(&file).unwrap()[..(std::fs::metadata(&file).unwrap().len() / 2) as usize]
            .to_vec(),
        b"not safetensors".to_vec(),
        Vec::new(),
    ] {
        let d = variant(&|_| {});
        std::fs::write(d.join(&file_name), bytes).unwrap();
        both_refuse(&d, &[&file_name, "truncated"]);
    }
    // The tensor file missing.
    let d = variant(&|_| {});
    std::fs::remove_file(d.join(&file_name)).unwrap();
    both_refuse(&d, &[&file_name]);
    // A checkpoint of another configuration than the run's: refused on resume, naming the
    // manifest (here the learning rate differs).
    let mut other = info();
    other.lr = 2e-3;
    let (m2, t2) = model_configs(&other, ID, 1);
    assert_eq!(m2, m);
    let e = format!("{:#}", resume_trainer(&good, &m2, &t2).err().unwrap());
    assert!(
        e.contains("checkpoint.json") && e.contains("another configuration"),
        "{e}"
    );
    // Another model's configuration is refused by both.
    let critic = ModelId {
        stage: Stage::Pick,
        role: edf_cli::run::Role::Critic,
    };
    let (mc, tc) = model_configs(&info(), critic, 1);
    assert!(load_model(&good, Some(&mc)).is_err());
    let e = format!("{:#}", resume_trainer(&good, &mc, &tc).err().unwrap());
    assert!(e.contains("checkpoint.json"), "{e}");
}
