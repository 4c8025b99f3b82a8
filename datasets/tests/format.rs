//! `[data] format`: how a config names the dataset's storage, and what a saved config keeps.

use crossway_datasets::{DataConfig, DataFormat};

#[test]
fn format_is_auto_unless_named_and_left_out_of_saved_configs_when_auto() {
    let auto: DataConfig = toml::from_str(r#"path = "demos.zarr""#).unwrap();
    assert_eq!(auto.format, DataFormat::Auto);
    // Configs saved before LeRobot datasets were read carry no `format`: they stay the same.
    assert!(!toml::to_string(&auto).unwrap().contains("format"));
    let named: DataConfig = toml::from_str("path = \"d\"\nformat = \"lerobot\"").unwrap();
    assert_eq!(named.format, DataFormat::LeRobot);
    assert!(toml::to_string(&named)
        .unwrap()
        .contains(r#"format = "lerobot""#));
    let err = toml::from_str::<DataConfig>("format = \"hdf5\"")
        .unwrap_err()
        .to_string();
    assert!(err.contains("hdf5") && err.contains("lerobot"), "{err}");
}

#[test]
fn auto_finds_a_lerobot_dataset_by_its_info_json() {
    let dir = tempfile::tempdir().unwrap();
    assert_eq!(DataFormat::Auto.resolve(dir.path()), DataFormat::Zarr);
    std::fs::create_dir(dir.path().join("meta")).unwrap();
    std::fs::write(dir.path().join("meta/info.json"), "{}").unwrap();
    assert_eq!(DataFormat::Auto.resolve(dir.path()), DataFormat::LeRobot);
    assert_eq!(DataFormat::Zarr.resolve(dir.path()), DataFormat::Zarr);
    assert_eq!(
        DataFormat::LeRobot.pusht_keys(),
        ("observation.image", "observation.state")
    );
    assert_eq!(DataFormat::Zarr.pusht_keys(), ("img", "state"));
}
