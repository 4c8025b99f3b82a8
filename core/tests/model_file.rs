//! The model file parser: every byte string is a valid model or a typed error, never a panic.

mod common;

use common::*;
use crossway_core::error::{ConfigError, ModelFileError};
use crossway_core::model_file::{Model, WriteError};
use proptest::prelude::*;

#[test]
fn round_trip_reads_tensors_in_place() {
    let cfg = small_config();
    let owned = Owned::of(&cfg);
    let file = write(&cfg, &owned.views()).unwrap();
    let m = Model::parse(&file).unwrap();
    assert_eq!(m.header().unet, cfg);
    assert_eq!(m.file_len(), file.len());
    let entries: Vec<_> = m.tensors().collect();
    assert_eq!(entries.len(), owned.names.len());
    for (i, e) in entries.iter().enumerate() {
        assert_eq!(e.name, owned.names[i]);
        assert_eq!(e.shape.as_slice(), owned.shapes[i].as_slice());
        let got: Vec<f32> = m.tensor(e.name).unwrap().iter().collect();
        assert_eq!(got, owned.data[i]);
        // In place: the view points into the input buffer.
        let bytes = m.tensor(e.name).unwrap().as_bytes();
        let base = file.as_ptr() as usize;
        assert!(bytes.as_ptr() as usize >= base && (bytes.as_ptr() as usize) < base + file.len());
    }
}

#[test]
fn trailing_bytes_after_the_image_are_ignored() {
    let mut file = small_model();
    let n = file.len();
    file.extend_from_slice(&[0xFF; 64]);
    assert_eq!(Model::parse(&file).unwrap().file_len(), n);
}

#[test]
fn typed_errors() {
    let good = small_model();
    assert!(matches!(
        Model::parse(&good[..10]),
        Err(ModelFileError::Truncated {
            needed: 24,
            len: 10
        })
    ));
    let mut f = good.clone();
    f[0] = b'X';
    assert!(matches!(Model::parse(&f), Err(ModelFileError::BadMagic(_))));
    let mut f = good.clone();
    f[4] = 7;
    assert_eq!(
        Model::parse(&f).unwrap_err(),
        ModelFileError::UnsupportedVersion {
            found: 7,
            supported: 6
        }
    );
    assert!(matches!(
        Model::parse(&good[..good.len() - 1]),
        Err(ModelFileError::Truncated { .. })
    ));
    let mut f = good.clone();
    let last = f.len() - 1;
    f[last] ^= 1;
    assert!(matches!(
        Model::parse(&f),
        Err(ModelFileError::ChecksumMismatch { .. })
    ));
    // A valid CRC over an invalid configuration: horizon 8 -> 7 is a varint byte in the header.
    let mut f = good.clone();
    let at = 24 + 1; // action_dim, then horizon
    assert_eq!(f[at], 8);
    f[at] = 7;
    reseal(&mut f);
    assert_eq!(
        Model::parse(&f).unwrap_err(),
        ModelFileError::Config(ConfigError::HorizonNotDivisible {
            horizon: 7,
            divisor: 2
        })
    );
}

#[test]
fn writer_rejects_tensors_that_do_not_match_the_config() {
    let cfg = small_config();
    let mut owned = Owned::of(&cfg);
    owned.shapes[4] = vec![owned.data[4].len() as u32];
    let err = write_err(&cfg, &owned);
    assert_eq!(
        err,
        WriteError::Invalid(ModelFileError::TensorShapeMismatch { index: 4 })
    );
    let mut owned = Owned::of(&cfg);
    owned.names[3] = "down_modules.0.0.blocks.9.block.0.weight".into();
    let err = write_err(&cfg, &owned);
    assert_eq!(
        err,
        WriteError::Invalid(ModelFileError::TensorNameMismatch { index: 3 })
    );
    let mut owned = Owned::of(&cfg);
    owned.names.pop();
    owned.shapes.pop();
    owned.data.pop();
    assert!(matches!(
        write_err(&cfg, &owned),
        WriteError::Invalid(ModelFileError::MalformedTensorEntry { .. })
    ));
}

fn write_err(cfg: &crossway_core::config::UnetConfig, owned: &Owned) -> WriteError {
    match write(cfg, &owned.views()) {
        Ok(_) => panic!("the writer accepted tensors that do not match the configuration"),
        Err(e) => e,
    }
}

fn parse_is_total(bytes: &[u8]) {
    // Either outcome is fine; a panic or an out-of-bounds read is not.
    if let Ok(m) = Model::parse(bytes) {
        let _ = m.tensors().count();
        let _ = m.unet().unwrap();
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        parse_is_total(&bytes);
    }

    #[test]
    fn random_bytes_behind_a_valid_prelude_never_panic(
        body in proptest::collection::vec(any::<u8>(), 0..400),
        header_len in 0u32..400,
    ) {
        let mut f = Vec::new();
        f.extend_from_slice(b"CRWY");
        f.extend_from_slice(&1u16.to_le_bytes());
        f.extend_from_slice(&[0, 0]);
        f.extend_from_slice(&header_len.to_le_bytes());
        let data_off = (24 + header_len).div_ceil(16) * 16;
        f.extend_from_slice(&data_off.to_le_bytes());
        f.extend_from_slice(&((24 + body.len()) as u32).to_le_bytes());
        f.extend_from_slice(&[0; 4]);
        f.extend_from_slice(&body);
        reseal(&mut f);
        parse_is_total(&f);
    }

    #[test]
    fn corrupted_files_give_errors(edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8), seal in any::<bool>()) {
        let good = small_model();
        let mut f = good.clone();
        for (i, v) in edits {
            let i = i.index(f.len());
            f[i] = v;
        }
        if seal {
            reseal(&mut f);
        }
        match Model::parse(&f) {
            Ok(m) => {
                // Edits survive only with a resealed CRC, and then only as a valid model: tensor
                // data, or a header that still validates (say n_obs_steps 2 -> 1, or another
                // horizon the levels divide: no tensor's shape depends on it).
                prop_assert!(seal || f == good);
                let unet = &m.header().unet;
                prop_assert!(unet.validate().is_ok());
                prop_assert!(m.header().policy.validate(unet).is_ok());
                let original = Model::parse(&good).unwrap();
                let same_shapes = crossway_core::config::UnetConfig {
                    horizon: original.header().unet.horizon,
                    ..unet.clone()
                };
                prop_assert_eq!(&same_shapes, &original.header().unet);
            }
            Err(_) => prop_assert!(f != good),
        }
    }

    #[test]
    fn truncation_is_an_error(cut in 0usize..1_000_000) {
        let good = small_model();
        let cut = cut % good.len();
        prop_assert!(Model::parse(&good[..cut]).is_err());
    }
}
