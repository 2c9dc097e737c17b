//! TLS with client-certificate authentication: a client holding a
//! certificate from the configured CA is served; one without is refused.

mod common;

use common::*;
use dronedar_server::TlsConfig;
use dronedar_server::proto::{GetModelInfoRequest, ranging_client::RangingClient};
use rcgen::{BasicConstraints, CertificateParams, IsCa, Issuer, KeyPair};
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

struct Pki {
    ca_pem: String,
    server: (String, String),
    client: (String, String),
}

fn pki() -> Pki {
    let ca_key = KeyPair::generate().unwrap();
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let issuer = Issuer::new(ca_params, ca_key);
    let leaf = |names: Vec<String>| {
        let key = KeyPair::generate().unwrap();
        let cert = CertificateParams::new(names)
            .unwrap()
            .signed_by(&key, &issuer)
            .unwrap();
        (cert.pem(), key.serialize_pem())
    };
    Pki {
        ca_pem: ca.pem(),
        server: leaf(vec!["localhost".into()]),
        client: leaf(vec!["tracker-1".into()]),
    }
}

async fn channel(url: &str, tls: ClientTlsConfig) -> Result<Channel, tonic::transport::Error> {
    Channel::from_shared(url.to_owned())
        .unwrap()
        .tls_config(tls)?
        .connect()
        .await
}

#[tokio::test]
async fn mutual_tls_serves_clients_with_a_certificate_and_refuses_others() {
    let p = pki();
    let dir = temp_dir("tls");
    let write = |name: &str, text: &str| {
        let f = dir.join(name);
        std::fs::write(&f, text).unwrap();
        f
    };
    let mut cfg = config(write_model(false));
    cfg.tls = Some(TlsConfig {
        cert: write("server.pem", &p.server.0),
        key: write("server.key", &p.server.1),
        client_ca: Some(write("ca.pem", &p.ca_pem)),
    });
    let server = TestServer::spawn(cfg).await;
    let url = format!("https://127.0.0.1:{}", server.addr.port());
    let base = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(&p.ca_pem))
        .domain_name("localhost");

    let with_cert = base
        .clone()
        .identity(Identity::from_pem(&p.client.0, &p.client.1));
    let mut info = None;
    for _ in 0..200 {
        if let Ok(ch) = channel(&url, with_cert.clone()).await
            && let Ok(r) = RangingClient::new(ch)
                .get_model_info(GetModelInfoRequest {})
                .await
        {
            info = Some(r.into_inner());
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(25)).await;
    }
    assert_eq!(info.expect("mTLS client served").name, "test-linear");

    // No client certificate: the handshake or the first call fails.
    let refused = match channel(&url, base).await {
        Err(_) => true,
        Ok(ch) => RangingClient::new(ch)
            .get_model_info(GetModelInfoRequest {})
            .await
            .is_err(),
    };
    assert!(refused, "a client without a certificate must be refused");
    // Plain text to a TLS port does not work either.
    let plain = Channel::from_shared(format!("http://127.0.0.1:{}", server.addr.port()))
        .unwrap()
        .connect()
        .await;
    if let Ok(ch) = plain {
        assert!(
            RangingClient::new(ch)
                .get_model_info(GetModelInfoRequest {})
                .await
                .is_err()
        );
    }
    server.stop().await.unwrap();
}
