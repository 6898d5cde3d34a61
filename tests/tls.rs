//! TLS on both transports with certificates made at test time (rcgen): a tonic client and a
//! rustls HTTPS client that trust the CA get answers; plaintext clients and clients trusting another
//! CA do not; with `tls_client_ca` a client without a certificate signed by that CA is refused.

mod support;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rcgen::{BasicConstraints, CertificateParams, IsCa, Issuer, KeyPair};
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};

use scancov::api::grpc::pb;
use scancov::api::grpc::pb::covariance_service_client::CovarianceServiceClient;
use support::models::put_model;
use support::{Server, room_sequence};

/// A CA: its PEM certificate and what signs with it.
fn ca(name: &str) -> (String, Issuer<'static, KeyPair>) {
    let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, name);
    let key = KeyPair::generate().unwrap();
    let cert = params.self_signed(&key).unwrap();
    (cert.pem(), Issuer::new(params, key))
}

/// A leaf for `localhost` signed by `issuer`: (certificate PEM, key PEM).
fn leaf(issuer: &Issuer<'static, KeyPair>, client: bool) -> (String, String) {
    let mut params = CertificateParams::new(vec!["localhost".to_string()]).unwrap();
    params.extended_key_usages.push(if client {
        rcgen::ExtendedKeyUsagePurpose::ClientAuth
    } else {
        rcgen::ExtendedKeyUsagePurpose::ServerAuth
    });
    let key = KeyPair::generate().unwrap();
    let cert = params.signed_by(&key, issuer).unwrap();
    (cert.pem(), key.serialize_pem())
}

struct Pki {
    ca: String,
    other_ca: String,
    client: (String, String),
    server_cert: PathBuf,
    server_key: PathBuf,
    client_ca: PathBuf,
}

fn pki(dir: &Path) -> Pki {
    let (ca_pem, issuer) = ca("scancov test CA");
    let (other_ca, _) = ca("someone else");
    let (client_ca_pem, client_issuer) = ca("fleet clients");
    let (cert, key) = leaf(&issuer, false);
    let write = |name: &str, text: &str| {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    };
    Pki {
        server_cert: write("server.pem", &cert),
        server_key: write("server.key", &key),
        client_ca: write("clients-ca.pem", &client_ca_pem),
        client: leaf(&client_issuer, true),
        ca: ca_pem,
        other_ca,
    }
}

fn start(dir: &Path, pki: &Pki, mutual: bool) -> Server {
    let root = dir.join("data");
    if !root.exists() {
        room_sequence(&root.join("room"), 2);
        put_model(&dir.join("models"), "localization", 1, "linear.onnx");
    }
    let models = dir.join("models");
    let mut flags = vec![
        "--models",
        models.to_str().unwrap(),
        "--tls-cert",
        pki.server_cert.to_str().unwrap(),
        "--tls-key",
        pki.server_key.to_str().unwrap(),
    ];
    if mutual {
        flags.extend(["--tls-client-ca", pki.client_ca.to_str().unwrap()]);
    }
    Server::start(&dir.join(format!("jobs-{mutual}.db")), &root, &flags)
}

/// A rustls client configuration trusting `trusted_ca`, with a client certificate if given.
#[allow(deprecated)] // the ring provider, as the server uses (src/api/tls.rs)
fn client_config(
    trusted_ca: &str,
    identity: Option<&(String, String)>,
) -> Arc<rustls::ClientConfig> {
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut roots = rustls::RootCertStore::empty();
    for c in CertificateDer::pem_slice_iter(trusted_ca.as_bytes()) {
        roots.add(c.unwrap()).unwrap();
    }
    let builder = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots);
    Arc::new(match identity {
        Some((cert, key)) => {
            let chain = CertificateDer::pem_slice_iter(cert.as_bytes())
                .collect::<Result<Vec<_>, _>>()
                .unwrap();
            let key = PrivateKeyDer::from_pem_slice(key.as_bytes()).unwrap();
            builder.with_client_auth_cert(chain, key).unwrap()
        }
        None => builder.with_no_client_auth(),
    })
}

/// `GET /healthz` over HTTPS (HTTP/1.1 on a rustls stream): the status code, or why not.
/// (reqwest's rustls features would either build aws-lc from C or make every plain client in
/// the test suite need an installed provider; a bare rustls stream tests the same server.)
async fn healthz(server: &Server, config: Arc<rustls::ClientConfig>) -> Result<u16, String> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let tcp = tokio::net::TcpStream::connect(server.http)
        .await
        .map_err(|e| e.to_string())?;
    let name = rustls::pki_types::ServerName::try_from("localhost").unwrap();
    let mut tls = tokio_rustls::TlsConnector::from(config)
        .connect(name, tcp)
        .await
        .map_err(|e| format!("handshake: {e}"))?;
    tls.write_all(b"GET /healthz HTTP/1.1\r\nhost: localhost\r\nconnection: close\r\n\r\n")
        .await
        .map_err(|e| format!("write: {e}"))?;
    let mut answer = Vec::new();
    // TLS 1.3 reports a refused client certificate after the handshake: on the first read.
    tls.read_to_end(&mut answer)
        .await
        .map_err(|e| format!("read: {e}"))?;
    let text = String::from_utf8_lossy(&answer);
    let status = text
        .split_whitespace()
        .nth(1)
        .ok_or(format!("no status line: {text:?}"))?;
    status
        .parse()
        .map_err(|_| format!("bad status line: {text:?}"))
}

async fn list_models(
    server: &Server,
    tls: Option<ClientTlsConfig>,
) -> Result<pb::ListModelsResponse, String> {
    let scheme = if tls.is_some() { "https" } else { "http" };
    let mut endpoint = Endpoint::from_shared(format!("{scheme}://{}", server.grpc)).unwrap();
    if let Some(tls) = tls {
        endpoint = endpoint.tls_config(tls).map_err(|e| e.to_string())?;
    }
    let channel = endpoint
        .connect()
        .await
        .map_err(|e| format!("connect: {e:?}"))?;
    CovarianceServiceClient::new(channel)
        .list_models(pb::ListModelsRequest {})
        .await
        .map(|r| r.into_inner())
        .map_err(|e| format!("{e:?}"))
}

fn grpc_tls(ca: &str, identity: Option<&(String, String)>) -> ClientTlsConfig {
    let config = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(ca))
        .domain_name("localhost");
    match identity {
        Some((cert, key)) => config.identity(Identity::from_pem(cert, key)),
        None => config,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn both_transports_serve_tls_to_clients_that_trust_the_ca_only() {
    let dir = tempfile::tempdir().unwrap();
    let pki = pki(dir.path());
    let server = start(dir.path(), &pki, false);
    let http = format!("http://{}/healthz", server.http);

    let listed = list_models(&server, Some(grpc_tls(&pki.ca, None)))
        .await
        .unwrap();
    assert_eq!(listed.models.len(), 1);
    assert_eq!(
        healthz(&server, client_config(&pki.ca, None)).await,
        Ok(200)
    );

    let plain = list_models(&server, None).await;
    assert!(plain.is_err(), "plaintext gRPC must fail: {plain:?}");
    let plain = reqwest::Client::new().get(http).send().await;
    assert!(plain.is_err(), "plaintext REST must fail: {plain:?}");
    let wrong = list_models(&server, Some(grpc_tls(&pki.other_ca, None))).await;
    assert!(
        wrong.is_err(),
        "a client trusting another CA must fail: {wrong:?}"
    );
    let wrong = healthz(&server, client_config(&pki.other_ca, None)).await;
    assert!(
        wrong.as_ref().is_err_and(|e| e.contains("handshake")),
        "{wrong:?}"
    );
    server.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_needs_a_client_certificate_from_the_client_ca() {
    let dir = tempfile::tempdir().unwrap();
    let pki = pki(dir.path());
    let server = start(dir.path(), &pki, true);

    let with = list_models(&server, Some(grpc_tls(&pki.ca, Some(&pki.client)))).await;
    assert_eq!(with.unwrap().models.len(), 1);
    let ok = healthz(&server, client_config(&pki.ca, Some(&pki.client))).await;
    assert_eq!(ok, Ok(200));

    let without = list_models(&server, Some(grpc_tls(&pki.ca, None))).await;
    assert!(
        without.is_err(),
        "no client certificate must fail: {without:?}"
    );
    let without = healthz(&server, client_config(&pki.ca, None)).await;
    assert!(without.is_err(), "{without:?}");
    // A certificate from a CA the server does not name for clients.
    let (_, stranger_issuer) = ca("not the fleet");
    let stranger = leaf(&stranger_issuer, true);
    let rejected = list_models(&server, Some(grpc_tls(&pki.ca, Some(&stranger)))).await;
    assert!(rejected.is_err(), "{rejected:?}");
    let rejected = healthz(&server, client_config(&pki.ca, Some(&stranger))).await;
    assert!(rejected.is_err(), "{rejected:?}");
    server.stop();
}

#[test]
fn bad_tls_files_fail_the_start_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let pki = pki(dir.path());
    let not_pem = dir.path().join("notes.txt");
    std::fs::write(&not_pem, "not a certificate\n").unwrap();
    let cases = [
        (
            not_pem.clone(),
            pki.server_key.clone(),
            "no PEM certificate",
        ),
        (
            pki.server_cert.clone(),
            not_pem.clone(),
            "no PEM private key",
        ),
        (
            dir.path().join("absent.pem"),
            pki.server_key.clone(),
            "absent.pem",
        ),
    ];
    for (cert, key, needle) in cases {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_scancov"))
            .args([
                "serve",
                "--grpc-addr",
                "127.0.0.1:0",
                "--http-addr",
                "127.0.0.1:0",
                "--db",
            ])
            .arg(dir.path().join("x.db"))
            .arg("--tls-cert")
            .arg(&cert)
            .arg("--tls-key")
            .arg(&key)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{needle}: started");
        assert!(stderr.contains(needle), "{needle} not in {stderr}");
    }
}
