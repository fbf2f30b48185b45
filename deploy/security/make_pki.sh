#!/usr/bin/env bash
# Test/lab credentials for a secured run: a CA, the router's TLS certificate,
# and user/password files for the users the ACL (acl.json5) knows.
#
#   deploy/security/make_pki.sh DIR [NAME_OR_IP ...]
#
# NAME_OR_IP: every name and address clients use to reach the router (they
# are checked against the certificate). Default: router localhost 127.0.0.1
# (router is its name inside deploy/compose.secure.yaml). Writes into DIR:
#   ca.pem ca.key               the CA (keep ca.key off the hosts)
#   router.pem router.key       the router's certificate and key
#   users.txt                   the router's dictionary: user:password lines
#   world.password uav.password gcs.password observer.password
# A real deployment uses its own CA and passwords; these are random, for labs and tests.
set -euo pipefail
dir=${1:?usage: make_pki.sh DIR [NAME_OR_IP ...]}
shift || true
[ $# -gt 0 ] || set -- router localhost 127.0.0.1
command -v openssl >/dev/null || { echo "make_pki.sh: openssl is required (apt-get install -y openssl)" >&2; exit 2; }
mkdir -p "$dir"
cd "$dir"
umask 077

san=""
for n in "$@"; do
  if [[ $n =~ ^[0-9.]+$ || $n == *:* ]]; then san+="IP:$n,"; else san+="DNS:$n,"; fi
done
san=${san%,}

openssl req -x509 -newkey rsa:2048 -nodes -days 365 -subj "/CN=cf-uavs-mtst CA" \
  -keyout ca.key -out ca.pem 2>/dev/null
openssl req -newkey rsa:2048 -nodes -subj "/CN=$1" -keyout router.key -out router.csr 2>/dev/null
printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n' \
  "$san" > router.ext
openssl x509 -req -in router.csr -CA ca.pem -CAkey ca.key -CAcreateserial -days 365 \
  -extfile router.ext -out router.pem 2>/dev/null
rm -f router.csr router.ext ca.srl

: > users.txt
for user in world uav gcs observer; do
  pw=$(openssl rand -hex 16)
  printf '%s\n' "$pw" > "$user.password"
  printf '%s:%s\n' "$user" "$pw" >> users.txt
done
# Certificates are public; the container user must be able to read the rest too.
chmod 644 ca.pem router.pem
chmod 640 router.key users.txt ./*.password
echo "make_pki.sh: wrote $(pwd): ca.pem router.pem router.key users.txt {world,uav,gcs,observer}.password (SAN $san)"
