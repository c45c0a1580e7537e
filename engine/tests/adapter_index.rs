//! `--adapter #K` picks the K-th adapter in enumeration order (one process per GPU on a cluster
//! node); an index beyond the list is refused with the numbered list.

use b3d_engine::{EngineError, Gpu, GpuOptions};

#[test]
fn an_adapter_is_picked_by_its_index() {
    let base = GpuOptions::default().with_env();
    let first = Gpu::new(GpuOptions { adapter: Some("#0".into()), ..base.clone() }).unwrap();
    let names = pollster::block_on(b3d_engine::gpu::list_adapters(base.backends));
    assert_eq!(first.info().name, names[0].name);
    let k = names.len();
    match Gpu::new(GpuOptions { adapter: Some(format!("#{k}")), ..base }) {
        Err(e @ EngineError::NoAdapter { .. }) => {
            let m = e.to_string();
            assert!(m.contains(&format!("'#{k}'")) && m.contains("#0 "), "{m}");
        }
        Err(e) => panic!("{e}"),
        Ok(g) => panic!("#{k} opened {}", g.info().name),
    }
}
