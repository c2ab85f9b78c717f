//! `rally doctor`: shows that libtorch loads and what it can use.

use anyhow::Result;

#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    let cuda = tch::Cuda::is_available();
    println!("libtorch threads: {}", tch::get_num_threads());
    println!("CUDA available:   {cuda}");
    if cuda {
        println!("CUDA devices:     {}", tch::Cuda::device_count());
    }
    let x = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
    let sum = x.sum(tch::Kind::Float).double_value(&[]);
    anyhow::ensure!(sum == 6.0, "libtorch computed 1+2+3 = {sum}");
    println!("libtorch works:   1+2+3 = {sum}");
    Ok(())
}
